"""
The plant is not the model: projection of the truth, error measures, the spillover study.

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
    g, gw = np.polynomial.legendre.leggauss(order)
    xs, ws = [], []
    for a, b in zip(breakpoints[:-1], breakpoints[1:]):
        panels = int(np.ceil(mu_max * (b - a) / np.pi)) + 2
        edges = np.linspace(a, b, panels + 1)
        half = 0.5 * np.diff(edges)[:, None]
        mid = 0.5 * (edges[1:] + edges[:-1])[:, None]
        xs.append((mid + half * g).ravel())
        ws.append((half * gw).ravel())
    return np.concatenate(xs), np.concatenate(ws)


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
    z, zb = np.asarray(truth, float), np.asarray(estimate, float)
    m, n = z.size // 2, zb.size // 2
    d_xi, d_eta = z[:n] - zb[:n], z[m:m + n] - zb[n:]
    return float(d_xi @ d_xi + d_eta @ d_eta)


def state_error_sq(truth, estimate):
    """Return the whole error in the energy norm: `error_norm_sq` plus the truth beyond ``N``."""
    z = np.asarray(truth, float)
    m, n = z.size // 2, np.asarray(estimate).size // 2
    tail = z[n:m] @ z[n:m] + z[m + n:] @ z[m + n:]
    return error_norm_sq(z, estimate) + float(tail)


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
    z, zb = np.asarray(truth, float), np.asarray(estimate, float)
    m, n = z.size // 2, zb.size // 2
    diff = z[:m] @ grid_shapes[:m] - zb[:n] @ grid_shapes[:n]
    return float(np.sqrt(np.mean(diff ** 2)))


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
        """Return the `Measures` of `estimate` against `truth`."""
        return Measures(error_norm_sq(truth, estimate), state_error_sq(truth, estimate),
                        deflection_error(truth, estimate, self.grid))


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
        from beam_observer.model.plant import ModalPlant
        self.plant = ModalPlant(self.plant.system, self.plant.dt, self.initial_state,
                                damping_ratio=self.plant.damping_ratio)

    def true_state(self):
        """``true_state``: the plant's fields on the observer's modes, ``(xi, eta)``."""
        return self.projection(self.plant.state)


def build_plant(settings, dt, initial='paper'):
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

    Raises
    ------
    ParameterError
        From `Settings.check_plant`, naming the parameter.

    """
    from beam_observer.model.fem import build_fem_system
    from beam_observer.model.plant import ModalPlant
    n_plant = settings['plant.modes']
    if settings['plant.model'] == 'fem':
        beam = settings.check_plant()
        plant_system = build_fem_system(beam, settings['plant.fem.elements'])
    else:
        plant_system = settings.plant_system()
    observer_system = settings.system(n_plant)
    z0 = paper_start(plant_system.omega, n_plant) if initial == 'paper' else None
    zeta = settings.values.get('plant.damping_ratio', 0.0)
    plant = ModalPlant(plant_system, dt, z0, damping_ratio=zeta)
    return PlantSetup(plant, Projection(observer_system.spectrum, plant_system),
                      observer_system, ErrorMeasures(observer_system.spectrum), z0)


def simulate_spillover(setup, observer, n_steps, signals=(), record_every=1, progress=None):
    """
    Step the plant and an observer side by side and record the three measures.

    Parameters
    ----------
    setup : PlantSetup
        The plant and its projection.
    observer : Observer
        Of ``N <= plant.modes`` modes of the observer's beam, stepping at the
        plant's ``dt``.
    n_steps : int
        Number of steps.
    signals : sequence of InputSignal
        The plant's input (also given to the observer).
    record_every : int
        Record every this many steps (and at step 0).
    progress : callable, optional
        ``progress(fraction)`` about 20 times.

    Returns
    -------
    t, e_norm_sq, state_error_sq, deflection_error : ndarray
        At the recorded steps.

    """
    from beam_observer.model.plant import input_vector
    plant = setup.plant
    n_inputs = plant.system.n_inputs
    n_rec = n_steps // record_every + 1
    out = np.empty((4, n_rec))
    every = max(1, n_steps // 20)

    def record(i):
        m = setup.measures(setup.true_state(), observer.state)
        out[:, i] = plant.time, m.e_norm_sq, m.state_error_sq, m.deflection_error

    record(0)
    for k in range(n_steps):
        u = input_vector(signals, n_inputs, plant.time)
        observer.step(plant.output(), u)
        plant.step(u)
        if (k + 1) % record_every == 0:
            record((k + 1) // record_every)
        if progress is not None and ((k + 1) % every == 0 or k + 1 == n_steps):
            progress((k + 1) / n_steps)
    return tuple(out)


# -- the study of the floor -----------------------------------------------------
SENSITIVITY_CASES = ('nominal', 'EI +2%', 'EI -2%', 'body mass +10%', 'body mass -10%',
                     'sensor 1 +5 mm')


def perturbation(settings, case):
    """Return the ``plant.beam.*`` overrides of one `SENSITIVITY_CASES` entry."""
    beam = settings.beam
    if case == 'nominal':
        return {}
    if case.startswith('EI'):
        return {'plant.beam.bending_stiffness':
                beam.bending_stiffness * (1.02 if '+' in case else 0.98)}
    if case.startswith('body mass'):
        return {'plant.beam.body_mass': beam.body_mass * (1.1 if '+' in case else 0.9)}
    if case == 'sensor 1 +5 mm':
        return {'plant.beam.sensor_positions':
                [beam.sensor_positions[0] + 0.005, *beam.sensor_positions[1:]]}
    raise ValueError(f'unknown case {case!r}')


def input_signals(settings, kind, t_end):
    """
    Return the study's input on ``plant.input.channel`` with ``plant.input.amplitude``.

    ``sine``: ``plant.input.frequency``; ``chirp``: 2 to 50 Hz, swept in
    ``t_end / 3`` and repeated, so that the last third (where the floor is
    measured) is one whole sweep.
    """
    from beam_observer.model.plant import InputSignal
    channel, amplitude = settings['plant.input.channel'], settings['plant.input.amplitude']
    if kind == 'sine':
        return [InputSignal('sine', channel, amplitude, settings['plant.input.frequency'])]
    if kind == 'chirp':
        return [InputSignal('chirp', channel, amplitude, 2.0, 50.0, t_end / 3.0)]
    raise ValueError(f'unknown input {kind!r}')


def floor(values):
    """Return the steady floor of a record: the median over its last third."""
    values = np.asarray(values)
    return float(np.median(values[-max(1, values.size // 3):]))


def settling(values):
    """
    Return the floor over the median of the middle third of a record.

    Near 1: the record has settled on its floor; well below 1 (say < 0.5):
    it was still falling, and `floor` is an upper bound, not the floor;
    well above 1 (> 2): still rising (a resonance building up).
    """
    values = np.asarray(values)
    third = max(1, values.size // 3)
    middle = float(np.median(values[third:values.size - third] if values.size > 2 else values))
    return floor(values) / middle if middle > 0 else 1.0


def spillover_study(settings, modes, gains, dt, t_end, inputs=('sine', 'chirp'),
                    cases=SENSITIVITY_CASES, sensitivity_inputs=('sine',), method='sampled',
                    record_every=10, progress=None):
    """
    Floors of the three measures for every (input, case, N, gamma).

    Parameters
    ----------
    settings : Settings
        ``plant.modes`` (``>= max(modes)``), ``plant.model``, the beams.
    modes : sequence of int
        Observer sizes ``N``.
    gains : sequence of float
        Uniform ``gamma`` values.
    dt, t_end : float
        Step and run length (s).
    inputs : sequence of {'sine', 'chirp'}
        Inputs of the nominal plant.
    cases : sequence of str
        `SENSITIVITY_CASES` entries; the perturbed ones are run with the
        `sensitivity_inputs` only.
    sensitivity_inputs : sequence of str
        Inputs of the perturbed plants.
    method : {'sampled', 'zoh'}
        Observer integrator.
    record_every : int
        Steps between recorded values.
    progress : callable, optional
        ``progress(fraction, label)`` after every run.

    Returns
    -------
    list of dict
        Keys ``input, case, modes, gamma, e_norm_sq, state_error_sq,
        deflection_error, e_norm_sq_start, settling`` (`settling` of
        ``||e_N||^2``: below 0.5 the run was too short to reach the floor).

    """
    from beam_observer.model.observer import Observer
    n_steps = int(round(t_end / dt))
    plan = [(case, kind) for case in cases
            for kind in (inputs if case == 'nominal' else sensitivity_inputs)]
    total, done, rows = len(plan) * len(modes) * len(gains), 0, []
    for case, kind in plan:
        st = type(settings)({**settings.values, **perturbation(settings, case)})
        setup = build_plant(st, dt)
        signals = input_signals(st, kind, t_end)
        for n in modes:
            system = setup.observer_system.truncated(n)
            for g in gains:
                setup.restart()
                obs = Observer(system, [g] * system.n_outputs, dt, method)
                _, e2, s2, dw = simulate_spillover(setup, obs, n_steps, signals, record_every)
                rows.append({'input': kind, 'case': case, 'modes': n, 'gamma': g,
                             'e_norm_sq': floor(e2), 'state_error_sq': floor(s2),
                             'deflection_error': floor(dw), 'e_norm_sq_start': e2[0],
                             'settling': settling(e2)})
                done += 1
                if progress is not None:
                    progress(done / total, f'{kind} {case} N={n} gamma={g:g}')
    return rows
