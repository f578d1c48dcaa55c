"""
Independent finite-element beam: Hermite-cubic elements, body, spring and piezo patches.

Euler-Bernoulli beam on ``[0, l]``, pinned at both ends (``w = 0``; the
natural condition ``w'' = 0`` follows), linear density ``rho``, stiffness
``EI``; the body is a lumped mass ``m`` and a spring ``kappa`` to ground at
the node ``x = l0``; piezo patch ``p`` on ``[a_p, e_p]`` acts as a pair of
nodal moments, ``+u_p`` on the slope at ``e_p`` and ``-u_p`` at ``a_p`` (the
virtual work of a moment ``u_p`` on the curvature over the patch,
``u_p (w'(e_p) - w'(a_p))``); the body force ``u_0`` acts on the
displacement at ``l0``.  Written from the element formulas only: this module
shares no code with the analytic spectral solver (`beam_observer.model.beam`),
so that it can catch errors there (``test/test_spectrum.py``).

Element ``[x_1, x_2]`` of length ``h``, ``xi = (x - x_1) / h``, degrees of
freedom ``(w_1, w_1', w_2, w_2')`` and the Hermite cubics::

    N_1 = 1 - 3 xi^2 + 2 xi^3      N_2 = h (xi - 2 xi^2 + xi^3)
    N_3 = 3 xi^2 - 2 xi^3          N_4 = h (xi^3 - xi^2)

Consistent mass ``rho h / 420 [[156, 22 h, 54, -13 h], ...]``; the stiffness
``int EI w''^2 dx = EI h (c^2 + d^2 / 3)`` with ``c`` the mean and ``d`` half
the change of the (linear) curvature over the element.

Numerics: a dense ``eigh(K, M)`` loses about ``eps * omega_max^2 / omega_1^2``
(relative) on the low modes, i.e. ~1e-5 at 400 elements.  Instead ``K = G^T
G`` (``G`` the exact element curvature factor, spring row ``sqrt(kappa)``)
and ``M = R^T R`` (Cholesky), and ``omega`` are the singular values of ``G
R^-1``: relative error ~ ``eps * omega_max / omega_1``.  The eigenvectors
``R^-1 u`` are those of ``eigh(K, M)``, M-orthonormal: ``phi_i^T M phi_j =
int rho phi_i phi_j dx + m phi_i(l0) phi_j(l0) = delta_ij``, the energy
inner product of the paper.  Slopes are scaled by ``s = l / n`` inside the
factorisation so that every degree of freedom has a comparable size.

`FemSystem` is the beam in its own modal coordinates (all ``2 n`` finite-
element modes), ``q'' + Omega^2 q = B1 u``, with ``xi = Omega q``, ``eta =
q'`` and physical outputs ``y = C1 xi`` (``w(l0)`` in m, ``w''(l_s)`` in 1/m,
from the finite-element field): `beam_observer.model.plant.ModalPlant`
advances it exactly with the input held over each step.  Structural damping
(``plant.damping_ratio`` zeta) is modal, ``2 zeta omega_k`` on each
finite-element mode (`beam_observer.model.plant.DampedFlow`), not Rayleigh:
no ``alpha M + beta K`` is assembled here.
"""

from dataclasses import dataclass

from beam_observer.model.errors import ParameterError
import numpy as np
import scipy.linalg

_MASS_REF = np.array([[156.0, 22.0, 54.0, -13.0], [22.0, 4.0, 13.0, -3.0],
                      [54.0, 13.0, 156.0, -22.0], [-13.0, -3.0, -22.0, 4.0]])


def _mesh(length, breakpoints, n_elements):
    """Nodes: every breakpoint is a node; segments get elements in proportion to their length."""
    edges = np.unique(np.concatenate([[0.0, length], np.asarray(breakpoints, float)]))
    counts = [max(1, int(round(n_elements * (b - a) / length)))
              for a, b in zip(edges[:-2], edges[1:-1])]
    counts.append(max(1, int(n_elements) - sum(counts)))
    parts = [np.linspace(a, b, c + 1)[:-1] for a, b, c in zip(edges[:-1], edges[1:], counts)]
    return np.concatenate(parts + [[length]])


class FiniteElementBeam:
    """
    Hermite-cubic finite-element model of the pinned beam with body and spring.

    Parameters
    ----------
    length, body_position : float
        ``l`` and ``l0`` in ``(0, l)`` (m).
    linear_density, bending_stiffness : float
        ``rho`` (kg/m), ``EI`` (N m^2).
    body_mass, spring_stiffness : float
        ``m`` (kg), ``kappa`` (N/m), both ``>= 0``.
    n_elements : int
        About this many elements (split in proportion to the segments between
        nodes that must exist: ``0, l0, l`` and `points`).
    points : sequence of float
        Further abscissae that must be nodes (sensors, patch ends), m.

    Attributes
    ----------
    x : ndarray
        Node abscissae (m); ``x[body_node] == l0``.
    omega : ndarray
        All ``2 n`` angular frequencies (rad/s), ascending.
    vectors : ndarray, shape (2 n_nodes, 2 n)
        Column ``k``: mode ``k`` at the nodes, ``(w_1, w_1', w_2, ...)``,
        M-orthonormal, slope at ``x = 0`` non-negative.

    """

    def __init__(self, length, body_position, linear_density, bending_stiffness,
                 body_mass, spring_stiffness, n_elements=200, points=()):
        l, l0 = float(length), float(body_position)
        if not 0.0 < l0 < l:
            raise ParameterError('beam.body_position', l0, f'0 < l0 < l = {l:g} m')
        if int(n_elements) < 2:
            raise ParameterError('plant.fem.elements', n_elements, 'an integer >= 2')
        self.length, self.body_position = l, l0
        self.linear_density = float(linear_density)
        self.bending_stiffness = float(bending_stiffness)
        self.body_mass, self.spring_stiffness = float(body_mass), float(spring_stiffness)
        self.x = x = _mesh(l, [l0, *points], n_elements)
        self.body_node = int(np.argmin(np.abs(x - l0)))
        h = np.diff(x)[:, None]
        n_el, n_dof = h.size, 2 * x.size
        s = l / n_el
        hp = np.concatenate([np.ones_like(h), h / s, np.ones_like(h), h / s], axis=1)
        m_el = self.linear_density * h[:, :, None] / 420.0 * _MASS_REF * hp[:, :, None] \
            * hp[:, None, :]
        ei = self.bending_stiffness
        c_mean = np.sqrt(ei * h) * np.array([0.0, -1.0, 0.0, 1.0]) / h ** 2 * hp
        c_diff = np.sqrt(ei * h / 3.0) * np.array([6.0, 3.0, -6.0, 3.0]) / h ** 2 * hp
        dofs = 2 * np.arange(n_el)[:, None] + np.arange(4)[None, :]
        mass = np.zeros((n_dof, n_dof))
        np.add.at(mass, (dofs[:, :, None], dofs[:, None, :]), m_el)
        curv = np.zeros((2 * n_el + 1, n_dof))
        rows = np.arange(n_el)[:, None]
        curv[2 * rows, dofs] = c_mean
        curv[2 * rows + 1, dofs] = c_diff
        body_dof = 2 * self.body_node
        curv[-1, body_dof] = np.sqrt(self.spring_stiffness)
        mass[body_dof, body_dof] += self.body_mass
        free = np.setdiff1d(np.arange(n_dof), [0, n_dof - 2])   # pinned: w = 0 at both ends
        chol = scipy.linalg.cholesky(mass[np.ix_(free, free)], lower=False)
        self._a = scipy.linalg.solve_triangular(chol, curv[:, free].T, trans='T',
                                                lower=False).T
        self._chol, self._free = chol, free
        self._dof_scale = np.tile([1.0, 1.0 / s], x.size)
        self._vectors = None

    @property
    def n_elements(self):
        """Return the number of elements."""
        return self.x.size - 1

    def frequencies(self, n_modes=None):
        """Return the first `n_modes` (default all) omega_j in rad/s, ascending."""
        sig = scipy.linalg.svdvals(self._a)[::-1]
        return sig if n_modes is None else sig[:n_modes]

    def modes(self):
        """
        Return all frequencies and M-orthonormal nodal mode vectors (cached).

        Returns
        -------
        omega : ndarray, shape (2 n,)
        vectors : ndarray, shape (2 n_nodes, 2 n)
            Physical degrees of freedom ``(w_i, w_i')`` per node.

        """
        if self._vectors is None:
            _, sig, vh = scipy.linalg.svd(self._a, full_matrices=False)
            omega, u = sig[::-1], vh[::-1].T
            full = np.zeros((2 * self.x.size, omega.size))
            full[self._free] = scipy.linalg.solve_triangular(self._chol, u, lower=False)
            full *= self._dof_scale[:, None] * np.where(full[1] < 0.0, -1.0, 1.0)
            self.omega, self._vectors = omega, full
        return self.omega, self._vectors

    def interpolation(self, points, derivative=0):
        """
        Return ``E`` with ``E @ d = d^k w / dx^k`` at `points` for nodal values ``d``.

        Parameters
        ----------
        points : array_like, shape (p,)
            Abscissae in ``[0, l]`` (m).
        derivative : {0, 1, 2}
            ``w``, ``w'`` or ``w''``.  ``w''`` jumps at a node between
            elements; there the mean of the two sides is taken.

        Returns
        -------
        ndarray, shape (p, 2 n_nodes)

        """
        pts = np.atleast_1d(np.asarray(points, float))
        out = np.zeros((pts.size, 2 * self.x.size))
        x, n_el = self.x, self.x.size - 1
        tol = 1e-12 * self.length
        for i, p in enumerate(pts):
            e_right = int(np.clip(np.searchsorted(x, p, side='right') - 1, 0, n_el - 1))
            elements = [e_right]
            at_node = np.flatnonzero(np.abs(x - p) <= tol)
            if derivative == 2 and at_node.size and 0 < at_node[0] < n_el:
                elements = [at_node[0] - 1, at_node[0]]
            for e in elements:
                out[i, 2 * e:2 * e + 4] += _hermite(x[e], x[e + 1], p, derivative) / len(elements)
        return out

    def body_dof(self):
        """Index of the displacement degree of freedom at ``l0``."""
        return 2 * self.body_node


def _hermite(x1, x2, p, k):
    """Row of ``d^k N_i / dx^k`` at `p` for the element ``[x1, x2]``, ``(w1, w1', w2, w2')``."""
    h = x2 - x1
    t = (p - x1) / h
    if k == 0:
        return np.array([1 - 3 * t ** 2 + 2 * t ** 3, h * (t - 2 * t ** 2 + t ** 3),
                         3 * t ** 2 - 2 * t ** 3, h * (t ** 3 - t ** 2)])
    if k == 1:
        return np.array([(-6 * t + 6 * t ** 2) / h, 1 - 4 * t + 3 * t ** 2,
                         (6 * t - 6 * t ** 2) / h, 3 * t ** 2 - 2 * t])
    if k == 2:
        return np.array([(-6 + 12 * t) / h ** 2, (-4 + 6 * t) / h,
                         (6 - 12 * t) / h ** 2, (-2 + 6 * t) / h])
    raise ValueError(f'derivative {k}: expected 0, 1 or 2')


def _beam_args(params):
    return (params.length, params.body_position, params.linear_density,
            params.bending_stiffness, params.body_mass, params.spring_stiffness)


@dataclass(frozen=True)
class FemSystem:
    """
    The finite-element beam in its own modal coordinates (duck-types `ModalSystem`).

    Attributes
    ----------
    omega : ndarray, shape (M,)
        Finite-element frequencies (rad/s), all ``M = 2 n`` modes.
    b1 : ndarray, shape (M, k + 1)
        ``phi_k . F``: body force at ``l0`` (column 0), patch moments.
    c1 : ndarray, shape (r, M)
        Physical outputs per unit ``xi_k = omega_k q_k``: ``phi_k(l0) /
        omega_k`` and ``phi_k''(l_s) / omega_k``.
    beam : FiniteElementBeam
    output_model : str
        Always ``physical``.

    """

    omega: np.ndarray
    b1: np.ndarray
    c1: np.ndarray
    beam: FiniteElementBeam
    output_names: tuple = ()
    input_names: tuple = ()
    output_model: str = 'physical'

    @property
    def n_modes(self):
        """Return the number of finite-element modes ``M``."""
        return self.omega.size

    @property
    def n_outputs(self):
        """``r``."""
        return self.c1.shape[0]

    @property
    def n_inputs(self):
        """``k + 1``."""
        return self.b1.shape[1]

    def mode_values(self, points, derivative=0):
        """``d^k phi_j / dx^k`` at `points`, shape ``(M, p)`` (the finite-element field)."""
        _, vectors = self.beam.modes()
        return (self.beam.interpolation(points, derivative) @ vectors).T


def build_fem_system(params, n_elements=200):
    """
    Build the finite-element beam of `params` and its modal system.

    Parameters
    ----------
    params : BeamParameters or any object with its attributes
        The plant's beam (sensors and patch ends become nodes).
    n_elements : int
        About this many elements.

    Returns
    -------
    FemSystem

    """
    points = [*params.sensor_positions, *params.patch_starts, *params.patch_ends]
    beam = FiniteElementBeam(*_beam_args(params), n_elements=n_elements, points=points)
    omega, vectors = beam.modes()
    n_dof = vectors.shape[0]
    force = np.zeros((n_dof, 1 + len(params.patch_starts)))
    force[beam.body_dof(), 0] = 1.0
    slope = beam.interpolation([*params.patch_ends, *params.patch_starts], 1)
    n_p = len(params.patch_starts)
    if n_p:
        force[:, 1:] = (slope[:n_p] - slope[n_p:]).T
    b1 = vectors.T @ force
    rows = [beam.interpolation([params.body_position], 0)]
    if params.sensor_positions:
        rows.append(beam.interpolation(params.sensor_positions, 2))
    c1 = (np.vstack(rows) @ vectors) / omega[None, :]
    outputs = ('body_displacement',) + tuple(
        f'curvature_{i + 1}' for i in range(len(params.sensor_positions)))
    inputs = ('body_force',) + tuple(f'piezo_{i + 1}' for i in range(n_p))
    return FemSystem(omega, b1, c1, beam, outputs, inputs)


def fem_frequencies(length, body_position, linear_density, bending_stiffness,
                    body_mass, spring_stiffness, n_elements=400, n_modes=10):
    """
    Return the first `n_modes` natural angular frequencies (rad/s), ascending.

    Parameters
    ----------
    length, body_position : float
        Beam length ``l`` and body abscissa ``l0`` in ``(0, l)`` (m).
    linear_density, bending_stiffness : float
        ``rho`` (kg/m) and ``EI`` (N m^2).
    body_mass, spring_stiffness : float
        Lumped mass ``m`` (kg) and grounded spring ``kappa`` (N/m) at ``l0``, both >= 0.
    n_elements : int
        Approximate total element count (split in proportion to ``l0`` and
        ``l - l0``).
    n_modes : int
        Number of modes returned.

    Returns
    -------
    numpy.ndarray
        ``omega_j``, shape ``(n_modes,)``.

    """
    beam = FiniteElementBeam(length, body_position, linear_density, bending_stiffness,
                             body_mass, spring_stiffness, n_elements)
    return beam.frequencies(n_modes)


def fem_mode_shapes(length, body_position, linear_density, bending_stiffness,
                    body_mass, spring_stiffness, n_elements=400, n_modes=10):
    """
    Return nodal mode shapes, M-orthonormal as ``eigh(K, M)`` would give them.

    Parameters are as in :func:`fem_frequencies`.

    Returns
    -------
    x_nodes : numpy.ndarray
        Node abscissae, shape ``(n_nodes,)``; ``l0`` is one of them.
    omega : numpy.ndarray
        Angular frequencies, shape ``(n_modes,)``, ascending.
    W : numpy.ndarray
        ``W[j, i]`` is the displacement of mode ``j`` at node ``i``, normalised so that
        ``int rho W_i W_j dx + m W_i(l0) W_j(l0) = delta_ij``; the sign makes the slope
        at ``x = 0`` non-negative.

    """
    beam = FiniteElementBeam(length, body_position, linear_density, bending_stiffness,
                             body_mass, spring_stiffness, n_elements)
    omega, vectors = beam.modes()
    return beam.x, omega[:n_modes], vectors[0::2, :n_modes].T.copy()
