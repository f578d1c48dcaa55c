"""
The plant beside the model: projection of the truth, error measures, `build_plant`.

The observer models the first ``N`` modes of the beam it assumes (``beam.*``);
the simulated plant has ``plant.modes`` modes of its own beam (``plant.beam.*``)
or is an independent finite-element beam (``plant.model: fem``).  To compare
them the plant's deflection ``w(x, t)`` and velocity ``v(x, t)`` are projected
on the observer beam's mode shapes ``W_j`` in that beam's energy inner
product ``<f, g> = int_0^l rho f g dx + m f(l0) g(l0)``::

    q_j = <w, W_j>,   eta_j = <v, W_j>,   xi_j = omega_j q_j       (j = 1 .. plant.modes)

(`Projection`).  The plant's field is ``w = sum_k q_k^P phi_k`` in its own
modes ``phi_k`` (``xi_k^P = omega_k^P q_k^P``, ``eta_k^P = q_k^P'``), so the
projection is the matrix ``P_jk = <W_j, phi_k>``: ``eta = P eta^P`` and
``xi = Omega P Omega_P^-1 xi^P``.  For the matched plant ``P = I`` (to the
orthogonality error of the spectrum, ~1e-12).

Error measures of a truth ``z = (xi, eta)`` (``plant.modes`` observer modes)
and an estimate ``zbar`` (``N`` modes):

``error_norm_sq``
    ``||e_N||^2 = sum_{j <= N} (xi_j - xibar_j)^2 + (eta_j - etabar_j)^2``.
``state_error_sq``
    the whole error in the energy norm: ``||e_N||^2 + sum_{j > N} xi_j^2 +
    eta_j^2`` (the estimate is zero beyond ``N``); always ``>= ||e_N||^2``.
    ``|z|^2`` is twice the energy: ``int EI w''^2 + kappa w(l0)^2 + int rho
    v^2 + m v(l0)^2``.
``deflection_error``
    RMS of ``w(x) - wbar(x)`` over `GRID_POINTS` equally spaced points of
    ``[0, l]``, in m, with ``w = sum_j (xi_j / omega_j) W_j``.
"""

from dataclasses import dataclass

import numpy as np

GRID_POINTS = 64
QUADRATURE_ORDER = 16


def paper_start(omega, n_nonzero=None):
    """
    ``Delta_j(0) = delta_j(0) = 1 / (j omega_j)`` on the first `n_nonzero` modes (default all).

    Returns ``z(0) = (xi, eta)``, shape ``(2 M,)`` for ``M = omega.size``.
    """
    omega = np.asarray(omega, float)
    d = 1.0 / (np.arange(1, omega.size + 1) * omega)
    if n_nonzero is not None:
        d[n_nonzero:] = 0.0
    return np.concatenate([d, d])


def _gauss(breakpoints, mu_max, order=QUADRATURE_ORDER):
    """Composite Gauss-Legendre nodes and weights, panels about half a wavelength of `mu_max`."""
    from beam_observer.core.beam import composite_gauss
    return composite_gauss(breakpoints, mu_max, order)


class Projection:
    """
    ``true_state`` in the observer's language: the plant's fields on the observer's modes.

    Parameters
    ----------
    observer_spectrum : Spectrum
        The first ``plant.modes`` modes of the beam the observer assumes.
    plant_system : ModalSystem or FemSystem
        The plant (its modes ``phi_k`` and frequencies ``omega_k^P``).
    exact_if_matched : bool
        A modal plant of the observer's own beam has the observer's modes,
        computed by the same code: then ``P = I`` exactly (the quadrature
        gives ``I`` to ~1e-12, which ``Omega P Omega^-1`` would amplify to
        ~1e-9 on ``xi``).

    Attributes
    ----------
    matrix : ndarray, shape (n_obs, M)
        ``P_jk = <W_j, phi_k>`` in the observer beam's inner product.

    """

    def __init__(self, observer_spectrum, plant_system, exact_if_matched=True):
        spec = observer_spectrum
        p = spec.params
        self.omega = spec.omega
        self.plant_omega = np.asarray(plant_system.omega)
        fem_beam = getattr(plant_system, 'beam', None)
        self.matched = (fem_beam is None and exact_if_matched
                        and plant_system.spectrum.params == p
                        and np.array_equal(self.plant_omega[:self.omega.size],
                                           self.omega[:self.plant_omega.size]))
        if self.matched:
            self.matrix = np.eye(self.omega.size, self.plant_omega.size)
            return
        if fem_beam is not None:
            breaks = np.unique(np.concatenate([fem_beam.x, [p.body_position]]))
            mu_max = max(spec.mu[-1], np.pi / np.min(np.diff(breaks)))
            plant_shapes = plant_system.mode_values
        else:
            pp = plant_system.spectrum.params
            breaks = np.unique([0.0, p.body_position, pp.body_position, p.length])
            mu_max = max(spec.mu[-1], plant_system.spectrum.mu[-1])
            plant_shapes = plant_system.spectrum.shapes
        x, w = _gauss(breaks, mu_max)
        body = np.array([p.body_position])
        mine = spec.shapes(x)
        theirs = plant_shapes(x)
        self.matrix = (p.linear_density * (mine * w) @ theirs.T
                       + p.body_mass * np.outer(spec.shapes(body)[:, 0],
                                                plant_shapes(body)[:, 0]))

    def __call__(self, plant_state):
        """
        Project a plant state ``(xi^P, eta^P)`` on the observer's modes.

        Returns
        -------
        ndarray, shape (2 n_obs,)
            ``(xi, eta)`` of the observer's beam.

        """
        z = np.asarray(plant_state, float)
        m = self.plant_omega.size
        if self.matched:
            return np.concatenate([self.matrix @ z[:m], self.matrix @ z[m:]])
        q = self.matrix @ (z[:m] / self.plant_omega)
        return np.concatenate([self.omega * q, self.matrix @ z[m:]])


# row-wise dot products: numpy >= 2's gufunc, else einsum (slower on a row of one)
_row_dot = getattr(np, 'vecdot', None) or (lambda a, b: np.einsum('ij,ij->i', a, b))


def error_blocks(truths, estimates, grid_shapes=None):
    """
    Return the three error measures of many estimates at once (the one implementation).

    `error_norm_sq`, `state_error_sq`, `deflection_error` and `ErrorMeasures`
    are this on a block of one row; a replay (`beam_observer.ros.bag`) calls it
    on blocks of thousands: two row-wise sums of squares and one matrix
    product per block.

    Parameters
    ----------
    truths : ndarray, shape (n, 2 M), or (xi, eta) of two of shape (n, M)
        Rows ``(xi, eta)`` of the observer's beam, ``M >= N`` modes (the two
        halves apart: no copy to put them side by side).
    estimates : ndarray, shape (n, 2 N)
        Rows ``(xibar, etabar)``.
    grid_shapes : ndarray, shape (M', p), optional
        ``W_j(x_i) / omega_j`` (`deflection_grid`) for ``M' >= M`` modes;
        None: no deflection error.

    Returns
    -------
    (ndarray, ndarray, ndarray or None)
        ``||e_N||^2``, ``state_error_sq`` and ``deflection_error`` (m), each of
        shape (n,).

    """
    if isinstance(truths, tuple):
        z_xi, z_eta = (np.asarray(t, dtype=float) for t in truths)
    else:
        z = np.asarray(truths, dtype=float)
        m = z.shape[1] // 2
        z_xi, z_eta = z[:, :m], z[:, m:]
    zb = np.asarray(estimates, dtype=float)
    m, n = z_xi.shape[1], zb.shape[1] // 2
    d_xi, d_eta = z_xi[:, :n] - zb[:, :n], z_eta[:, :n] - zb[:, n:]
    e2 = _row_dot(d_xi, d_xi) + _row_dot(d_eta, d_eta)
    t_xi, t_eta = z_xi[:, n:], z_eta[:, n:]
    s2 = e2 + (_row_dot(t_xi, t_xi) + _row_dot(t_eta, t_eta))
    if grid_shapes is None:
        return e2, s2, None
    # w - wbar = (xi - xibar) W on the first N modes plus xi W beyond (the estimate is zero
    # there): no difference of two large fields
    diff = d_xi @ grid_shapes[:n]
    if m > n:
        diff += t_xi @ grid_shapes[n:m]
    return e2, s2, np.sqrt(_row_dot(diff, diff) / diff.shape[1])


def _one(truth, estimate, grid_shapes=None):
    """`error_blocks` of one truth and one estimate."""
    return error_blocks(np.asarray(truth, dtype=float)[None],
                        np.asarray(estimate, dtype=float)[None], grid_shapes)


def error_norm_sq(truth, estimate):
    """
    ``||e_N||^2`` over the estimate's ``N`` modes.

    Parameters
    ----------
    truth : ndarray, shape (2 M,)
        ``(xi, eta)`` of the observer's beam, ``M >= N`` modes.
    estimate : ndarray, shape (2 N,)
        ``(xibar, etabar)``.

    """
    return float(_one(truth, estimate)[0][0])


def state_error_sq(truth, estimate):
    """Return the whole error in the energy norm: `error_norm_sq` plus the truth beyond ``N``."""
    return float(_one(truth, estimate)[1][0])


def deflection_error(truth, estimate, grid_shapes):
    """
    RMS of ``w - wbar`` on the grid of `grid_shapes` (m).

    Parameters
    ----------
    truth, estimate : ndarray
        As in `error_norm_sq`.
    grid_shapes : ndarray, shape (M, p)
        ``W_j(x_i) / omega_j`` (see `deflection_grid`), so that ``w = xi @
        grid_shapes``.

    """
    return float(_one(truth, estimate, grid_shapes)[2][0])


def deflection_grid(spectrum, points=GRID_POINTS):
    """``W_j(x_i) / omega_j`` on `points` equally spaced points of ``[0, l]``, shape (M, p)."""
    x = np.linspace(0.0, spectrum.params.length, points)
    return spectrum.shapes(x) / spectrum.omega[:, None]


@dataclass(frozen=True)
class Measures:
    """The three error measures of one estimate (see the module docstring)."""

    e_norm_sq: float
    state_error_sq: float
    deflection_error: float


class ErrorMeasures:
    """
    The three measures for an observer of ``N`` modes against a projected truth.

    Parameters
    ----------
    observer_spectrum : Spectrum
        The observer beam's first ``plant.modes`` modes (those of the truth).
    points : int
        Grid points of `deflection_error`.

    """

    def __init__(self, observer_spectrum, points=GRID_POINTS):
        self.grid = deflection_grid(observer_spectrum, points)

    def __call__(self, truth, estimate):
        """Return the `Measures` of `estimate` against `truth` (`block` of one row)."""
        e2, s2, dw = self.block(np.asarray(truth, dtype=float)[None],
                                np.asarray(estimate, dtype=float)[None])
        return Measures(float(e2[0]), float(s2[0]), float(dw[0]))

    def block(self, truths, estimates):
        """
        Return the three measures of rows of truths and estimates (`error_blocks`).

        Parameters
        ----------
        truths : ndarray, shape (n, 2 M), or (xi, eta) of shape (n, M) each
            The projected truths (`error_blocks`).
        estimates : ndarray, shape (n, 2 N)
            The estimates ``(xibar, etabar)``.

        Returns
        -------
        (ndarray, ndarray, ndarray)
            ``e_norm_sq``, ``state_error_sq``, ``deflection_error``, shape (n,).

        """
        return error_blocks(truths, estimates, self.grid)


@dataclass
class PlantSetup:
    """
    A simulated plant beside the observer's model (see `build_plant`).

    Attributes
    ----------
    plant : ModalPlant
        Advancing a `ModalSystem` (``plant.model: modal``) or a `FemSystem`.
    projection : Projection
        Plant state to the observer beam's first ``plant.modes`` modes.
    observer_system : ModalSystem
        The observer beam's first ``plant.modes`` modes (truncate for ``N``).
    measures : ErrorMeasures

    """

    plant: object
    projection: Projection
    observer_system: object
    measures: ErrorMeasures
    initial_state: object = None

    def restart(self):
        """Put a new plant at the initial state (same system, step and projection)."""
        from beam_observer.core.plant import ModalPlant
        self.plant = ModalPlant(self.plant.system, self.plant.dt, self.initial_state,
                                damping_ratio=self.plant.damping_ratio)

    def true_state(self):
        """``true_state``: the plant's fields on the observer's modes, ``(xi, eta)``."""
        return self.projection(self.plant.state)


def plant_noise(settings, n_outputs, seed=None):
    """
    Return the plant's `MeasurementNoise` (``plant.noise.sigma``, ``plant.noise.seed``), or None.

    None when every sigma is 0 (no noise generator: the outputs are exact).
    `seed` replaces ``plant.noise.seed`` if given.  The plant node and
    `build_plant` (``noise=True``) draw the same sequence for the same seed.
    """
    from beam_observer.core.plant import MeasurementNoise
    sigma = settings['plant.noise.sigma']
    if not any(s > 0 for s in sigma):
        return None
    return MeasurementNoise(sigma, n_outputs,
                            settings['plant.noise.seed'] if seed is None else seed)


def build_plant(settings, dt, initial='paper', noise=False, seed=None):
    """
    Build the plant that `settings` describe and its projection on the observer's modes.

    Parameters
    ----------
    settings : Settings
        ``plant.modes``, ``plant.model``, ``plant.fem.elements``,
        ``plant.beam.*`` and the observer's ``beam.*``, ``output_model``;
        ``plant.damping_ratio`` (modal damping ``2 zeta omega_j`` on every
        plant mode, the finite-element plant's own modes included; 0 when
        the settings have no such entry).
    dt : float
        Plant step (s).
    initial : {'paper', 'zero'}
        ``paper``: ``Delta_j = delta_j = 1 / (j omega_j)`` on the first
        ``plant.modes`` modes of the plant (its own frequencies).
    noise : bool
        Add the measurement noise ``plant.noise.sigma`` to the outputs (as
        the plant node does; `plant_noise`).  False: noise-free outputs.
    seed : int, optional
        The noise seed instead of ``plant.noise.seed``.

    Raises
    ------
    ParameterError
        From `Settings.check_plant`, naming the parameter.

    """
    from beam_observer.core.fem import build_fem_system
    from beam_observer.core.plant import ModalPlant
    n_plant = settings['plant.modes']
    if settings['plant.model'] == 'fem':
        beam = settings.check_plant()
        plant_system = build_fem_system(beam, settings['plant.fem.elements'])
    else:
        plant_system = settings.plant_system()
    observer_system = settings.system(n_plant)
    z0 = paper_start(plant_system.omega, n_plant) if initial == 'paper' else None
    zeta = settings.values.get('plant.damping_ratio', 0.0)
    plant = ModalPlant(plant_system, dt, z0, damping_ratio=zeta,
                       noise=plant_noise(settings, plant_system.n_outputs, seed) if noise
                       else None)
    return PlantSetup(plant, Projection(observer_system.spectrum, plant_system),
                      observer_system, ErrorMeasures(observer_system.spectrum), z0)
