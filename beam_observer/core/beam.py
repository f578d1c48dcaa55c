"""
Beam with an attached rigid body: the spectral problem and its mode shapes.

This module implements equation ``spectral`` of Zuyev and Kalosha, "A Dynamic
Observer for a Class of Infinite-Dimensional Vibrating Flexible Structures",
and the modal coefficients of equation ``prj``.

The frequency condition is derived here, not copied from the printed
``chareq`` (which has a sign error, see ``docs/derivation.md``).  On each side
of the body the pinned boundary conditions leave a combination of
``sin(mu x)`` and ``sinh(mu x)``; continuity of ``W, W', W''`` at ``l0`` fixes
the shape up to a factor (the Green's function of the bare beam)::

    W(x) = sin(mu t) sin(mu x) - sin(mu l) sinh(mu t) sinh(mu x) / sinh(mu l),   x <= l0
    W(x) = sin(mu s) sin(mu u) - sin(mu l) sinh(mu s) sinh(mu u) / sinh(mu l),   x >= l0

with ``s = l0``, ``t = l - l0``, ``u = l - x``.  The jump condition
``EI (W'''(l0-) - W'''(l0+)) = (kappa - omega^2 m) W(l0)`` then gives::

    D(mu) + 2 EI mu^3 / (kappa - omega^2 m) = 0,
    D(mu) = sin(mu s) sin(mu t) / sin(mu l) - sinh(mu s) sinh(mu t) / sinh(mu l),

where ``D(mu) / (2 EI mu^3)`` is the receptance ``G`` of the bare pinned
beam at ``l0`` (``G(0) = s^2 t^2 / (3 EI l)``, the static deflection under a
unit load).  Both ``G(omega^2)`` and ``1 / (kappa - omega^2 m)`` increase
strictly in ``omega^2`` between their poles, so there is exactly one root
between consecutive poles (the bare frequencies ``(n pi / l)^2 sqrt(EI /
rho)`` whose mode is not pinned by the body, and ``omega^2 = kappa / m``) and
none below the first pole: the rank-one interlacing that brackets every root.
Bare modes with a node at ``l0`` are eigenfunctions of the loaded beam too.

All hyperbolic functions appear only in the ratios above, which are evaluated
in exponentially scaled form, so thousands of modes can be computed without
overflow.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
import functools
from functools import cached_property

from beam_observer.core.errors import ParameterError
import numpy as np
from scipy.optimize import brentq

# |sin(n pi l0 / l)| below this: the bare mode n has a node at the body and is
# an exact eigenfunction of the loaded beam (it never feels m or kappa).
NODE_TOLERANCE = 1e-10
# Relative offset from a pole of the frequency function used for brackets.
POLE_OFFSET = 1e-13
# A body lighter than this fraction of the beam, or a spring softer than this
# fraction of EI / l^3, cannot move a frequency in double precision.
NEGLIGIBLE = 1e-14
# Modes normalised per quadrature batch (memory ~ NORM_CHUNK x quadrature nodes).
NORM_CHUNK = 64


@dataclass(frozen=True)
class BeamParameters:
    """
    Mechanical parameters of the beam, the body and the transducers.

    Parameters
    ----------
    length : float
        Beam length ``l`` in m.
    body_position : float
        Attachment point ``l0`` of the rigid body in m, ``0 < l0 < l``.
    linear_density : float
        Mass per unit length ``rho`` in kg/m.
    bending_stiffness : float
        Flexural rigidity ``EI`` in N m^2.
    body_mass : float
        Mass ``m`` of the rigid body in kg (``>= 0``).
    spring_stiffness : float
        Stiffness ``kappa`` of the spring holding the body in N/m (``>= 0``).
    sensor_positions : tuple of float
        Curvature sensor positions ``l_1, ..., l_{r-1}`` in m.
    patch_starts, patch_ends : tuple of float
        Piezo patch ``p`` occupies ``[a_p, e_p]`` (m); ``psi_p`` is its
        indicator function.

    """

    length: float = 1.875
    body_position: float = 1.378
    linear_density: float = 0.675
    bending_stiffness: float = 36.46
    body_mass: float = 0.5
    spring_stiffness: float = 100.0
    sensor_positions: tuple = (0.075, 0.716, 1.128, 1.555)
    patch_starts: tuple = (0.20, 1.60)
    patch_ends: tuple = (0.35, 1.75)

    def __post_init__(self):
        for name in ('sensor_positions', 'patch_starts', 'patch_ends'):
            object.__setattr__(self, name, tuple(float(v) for v in getattr(self, name)))
        self.validate()

    def validate(self):
        """
        Check every parameter; raise `ParameterError` naming the first bad one.

        Sensors and patches must lie inside ``(0, l)`` and avoid ``0, l0, l``
        (the support of ``psi_p`` must not meet ``{0, l0, l}``, as the paper
        requires after equation ``VF``).
        """
        def positive(name, value):
            if not np.isfinite(value) or value <= 0:
                raise ParameterError(name, value, 'a finite number > 0')

        def nonnegative(name, value):
            if not np.isfinite(value) or value < 0:
                raise ParameterError(name, value, 'a finite number >= 0')

        positive('length', self.length)
        positive('linear_density', self.linear_density)
        positive('bending_stiffness', self.bending_stiffness)
        nonnegative('body_mass', self.body_mass)
        nonnegative('spring_stiffness', self.spring_stiffness)
        l, l0 = self.length, self.body_position
        if not (np.isfinite(l0) and 0 < l0 < l):
            raise ParameterError('body_position', l0, f'0 < l0 < l = {l:g} m')
        tol = 1e-9 * l
        for i, x in enumerate(self.sensor_positions):
            if not (np.isfinite(x) and tol < x < l - tol) or abs(x - l0) <= tol:
                raise ParameterError(
                    'sensor_positions', list(self.sensor_positions),
                    f'every position inside (0, {l:g}) m and not at l0 = {l0:g} m '
                    f'(entry {i} is {x:g})')
        if len(self.patch_starts) != len(self.patch_ends):
            raise ParameterError(
                'patch_ends', list(self.patch_ends),
                f'as many entries as patch_starts ({len(self.patch_starts)})')
        for i, (a, e) in enumerate(zip(self.patch_starts, self.patch_ends)):
            ok = np.isfinite(a) and np.isfinite(e) and tol < a < e < l - tol
            if not ok or a - tol <= l0 <= e + tol:
                raise ParameterError(
                    'patch_starts/patch_ends', [a, e],
                    f'0 < a_p < e_p < {l:g} m with l0 = {l0:g} m outside [a_p, e_p] '
                    f'(patch {i})')


def _sinh_ratio(mu, a, b, cosh_b, c):
    """
    Return ``sinh(mu a) f(mu b) / sinh(mu c)`` without overflow.

    ``f`` is ``cosh`` when `cosh_b` else ``sinh``.  Requires ``a + b <= c``
    (up to rounding) and ``c > 0``; then the result is at most about 1.

    Parameters
    ----------
    mu : ndarray
        Wavenumbers, broadcast against `b`.
    a : float or ndarray
        Argument of the sinh in the numerator, ``mu a``.
    b : ndarray
        Argument of ``f`` in the numerator, ``mu b``.
    cosh_b : bool
        ``f = cosh`` if true, else ``sinh``.
    c : float
        Argument of the sinh in the denominator, ``mu c``.

    """
    ea = -np.expm1(-2.0 * mu * a)
    eb = np.exp(-2.0 * mu * b)
    eb = 1.0 + eb if cosh_b else -np.expm1(-2.0 * mu * b)
    ec = -np.expm1(-2.0 * mu * c)
    return np.exp(mu * (a + b - c)) * ea * eb / (2.0 * ec)


@dataclass
class Spectrum:
    """
    The first ``n`` eigenpairs of the spectral problem ``spectral``.

    Attributes
    ----------
    params : BeamParameters
    omega : ndarray, shape (n,)
        Angular frequencies ``omega_j`` in rad/s, increasing.
    mu : ndarray, shape (n,)
        Wavenumbers ``mu_j = (omega_j^2 rho / EI)^(1/4)`` in 1/m.
    node_mode : ndarray of bool, shape (n,)
        True where ``W_j`` is a bare pinned mode with a node at ``l0``.
    sin_mu_l : ndarray, shape (n,)
        ``sin(mu_j l)`` to full relative accuracy (see `wavenumbers`).
    scale : ndarray, shape (n,)
        Factor that makes the Green's-function shape (or ``sin(mu x)``)
        energy-normalised: ``<W_i, W_j> = delta_ij`` in the inner product
        ``int_0^l rho W_i W_j dx + m W_i(l0) W_j(l0)``.  ``W_j`` then has
        units of ``kg^(-1/2)``.

    """

    params: BeamParameters
    omega: np.ndarray
    mu: np.ndarray
    node_mode: np.ndarray
    sin_mu_l: np.ndarray = field(repr=False)
    scale: np.ndarray = field(repr=False)

    @property
    def n_modes(self):
        """Return the number of modes ``N``."""
        return self.omega.size

    def shapes(self, x, derivative=0):
        """
        Evaluate ``d^k W_j / dx^k`` at the points `x` (vectorised).

        Parameters
        ----------
        x : array_like, shape (p,)
            Points in ``[0, l]`` (m).
        derivative : int
            ``k`` in 0..3.  ``W'''`` is one-sided at ``l0``: the left value
            is returned for ``x <= l0``.

        Returns
        -------
        ndarray, shape (n, p)
            Row ``j`` holds ``W_j^{(k)}(x)`` in ``kg^(-1/2) m^(-k)``.

        """
        x = np.atleast_1d(np.asarray(x, dtype=float))
        return self._raw(x, derivative) * self.scale[:, None]

    def _raw(self, x, k):
        p = self.params
        l, s = p.length, p.body_position
        t = l - s
        mu = self.mu[:, None]
        out = np.empty((self.mu.size, x.size))
        left = x <= s
        # Green's-function shape (the beam pushed at l0), in scaled form.
        for side, mask in (('left', left), ('right', ~left)):
            if not mask.any():
                continue
            xs = x[mask][None, :]
            if side == 'left':
                v, far, sign = xs, t, 1.0
            else:
                v, far, sign = l - xs, s, -1.0
            trig = np.sin(mu * far) * np.sin(mu * v + k * np.pi / 2)
            hyp = self.sin_mu_l[:, None] * _sinh_ratio(mu, far, v, k % 2 == 1, l)
            out[:, mask] = (sign * mu) ** k * (trig - hyp)
        if self.node_mode.any():
            mu_n = self.mu[self.node_mode][:, None]
            out[self.node_mode] = mu_n ** k * np.sin(mu_n * x[None, :] + k * np.pi / 2)
        return out

    def inner_product(self, f_values, g_values, weights, at_body_f, at_body_g):
        """
        Energy inner product ``int rho f g dx + m f(l0) g(l0)`` by quadrature.

        Parameters
        ----------
        f_values, g_values : ndarray, shape (n, p)
            Function values at quadrature nodes.
        weights : ndarray, shape (p,)
            Quadrature weights (m).
        at_body_f, at_body_g : ndarray, shape (n,)
            Values at ``l0``.

        Returns
        -------
        ndarray, shape (n, n)

        """
        p = self.params
        gram = p.linear_density * (f_values * weights) @ g_values.T
        return gram + p.body_mass * np.outer(at_body_f, at_body_g)

    @cached_property
    def at_body(self):
        """``W_j(l0)`` for every mode (kg^-1/2)."""
        return self.shapes([self.params.body_position])[:, 0]


def quadrature_nodes(params, mu_max, order=16, per_half_wave=1.0):
    """
    Composite Gauss-Legendre nodes on ``[0, l0]`` and ``[l0, l]``.

    The mode shapes are smooth on each side of the body but ``W'''`` jumps at
    ``l0``, so the two segments are integrated separately.  Panels are about
    half a wavelength of the fastest mode long.

    Returns
    -------
    x, w : ndarray
        Nodes and weights (m).

    """
    return composite_gauss((0.0, params.body_position, params.length), mu_max, order,
                           per_half_wave)


def composite_gauss(breakpoints, mu_max, order=16, per_half_wave=1.0):
    """
    Composite Gauss-Legendre nodes and weights, one set of panels between each two breakpoints.

    Parameters
    ----------
    breakpoints : sequence of float
        Increasing points (m); each segment between two is integrated apart.
    mu_max : float
        Fastest wavenumber (1/m): panels are about half its wavelength long
        (shorter by the factor `per_half_wave`), at least two per segment.
    order : int
        Gauss-Legendre points per panel.
    per_half_wave : float
        Panels per half wavelength.

    Returns
    -------
    x, w : ndarray
        Nodes and weights (m).

    """
    g, gw = np.polynomial.legendre.leggauss(order)
    xs, ws = [], []
    for a, b in zip(breakpoints[:-1], breakpoints[1:]):
        panels = int(np.ceil(per_half_wave * mu_max * (b - a) / np.pi)) + 2
        edges = np.linspace(a, b, panels + 1)
        half = 0.5 * np.diff(edges)[:, None]
        mid = 0.5 * (edges[1:] + edges[:-1])[:, None]
        xs.append((mid + half * g).ravel())
        ws.append((half * gw).ravel())
    return np.concatenate(xs), np.concatenate(ws)


def _split(params, mu):
    """Write ``mu = n pi / l + delta`` with ``n`` the nearest bare index."""
    n = np.rint(np.asarray(mu) * params.length / np.pi)
    return n, np.asarray(mu) - n * np.pi / params.length


def _sin_mu_l(params, n, delta):
    """``sin(mu l)`` for ``mu = n pi / l + delta``, accurate near the bare poles."""
    return np.where(np.asarray(n) % 2 == 0, 1.0, -1.0) * np.sin(np.asarray(delta) * params.length)


def _receptance_and_impedance(params, n, delta):
    """Return ``D(mu)`` and ``kappa - omega^2 m`` at ``mu = n pi / l + delta``."""
    p = params
    mu = n * np.pi / p.length + delta
    l, s = p.length, p.body_position
    t = l - s
    d = np.sin(mu * s) * np.sin(mu * t) / _sin_mu_l(p, n, delta) - _sinh_ratio(mu, s, t, False, l)
    impedance = p.spring_stiffness - p.body_mass * p.bending_stiffness * mu ** 4 / p.linear_density
    return mu, d, impedance


def _frequency_local(params, n, delta):
    mu, d, impedance = _receptance_and_impedance(params, n, delta)
    return d + 2.0 * params.bending_stiffness * mu ** 3 / impedance


def frequency_function(params, mu):
    """
    Left side of the derived frequency condition, as a function of ``mu``.

    ``D(mu) + 2 EI mu^3 / (kappa - omega^2 m)`` with ``omega^2 = EI mu^4 /
    rho`` (see the module docstring).  Its zeros with ``mu > 0`` are the
    wavenumbers of the loaded beam (except the bare modes with a node at
    ``l0``).  Dimensionless; equal to ``2 EI mu^3 (G + 1 / (kappa - omega^2
    m))`` with ``G`` the bare receptance at ``l0``.  Not defined for ``m =
    kappa = 0`` (the bare beam, whose frequencies are known in closed form).
    """
    with np.errstate(divide='ignore', invalid='ignore'):
        return _frequency_local(params, *_split(params, mu))


def _poles(params, n_bare):
    """Bare wavenumbers (split into poles and node modes) and the body pole."""
    p = params
    n = np.arange(1, n_bare + 1)
    mu_bare = n * np.pi / p.length
    node = np.abs(np.sin(n * np.pi * p.body_position / p.length)) < NODE_TOLERANCE
    poles = list(mu_bare[~node])
    body = None
    merged = []
    if p.body_mass > 0 and p.spring_stiffness > 0:
        body = (p.spring_stiffness * p.linear_density
                / (p.body_mass * p.bending_stiffness)) ** 0.25
        # kappa / m equal to a bare frequency: the body sits still at its own
        # resonance, the bare mode is an eigenmode, and the two poles merge.
        close = np.abs(np.array(poles) - body) <= 1e-12 * body
        if close.any():
            merged = list(np.array(poles)[close])
        elif body < poles[-1]:      # above the last bare pole it bounds no wanted root
            poles.append(body)
    return np.unique(poles), mu_bare[node], body, np.array(merged)


def _root_at_pole(params, pole, body_pole, above):
    """
    Root within `POLE_OFFSET` of a pole, resolved in local coordinates.

    Next to a bare pole ``n pi / l`` the root is sought in ``delta`` (so that
    ``sin(mu l)`` keeps full relative accuracy); next to the body pole the
    equation is multiplied by the impedance ``kappa - omega^2 m``, which
    removes the pole.  Returns ``(n, delta)``.
    """
    p = params
    width = POLE_OFFSET * pole
    if body_pole is not None and pole == body_pole:
        def h(mu):
            mu, d, impedance = _receptance_and_impedance(p, *_split(p, mu))
            return d * impedance + 2.0 * p.bending_stiffness * mu ** 3
        a, b = (pole, pole + width) if above else (pole - width, pole)
        mu = brentq(h, a, b, xtol=1e-300, rtol=4 * np.finfo(float).eps, maxiter=4000)
        return _split(p, mu)
    n = float(np.rint(pole * p.length / np.pi))
    a, b = (np.finfo(float).tiny, width) if above else (-width, -np.finfo(float).tiny)
    delta = brentq(lambda d: _frequency_local(p, n, d), a, b,
                   xtol=1e-300, rtol=4 * np.finfo(float).eps, maxiter=4000)
    return n, delta


def wavenumbers(params, n_modes):
    """
    Wavenumbers ``mu_1 < ... < mu_N`` of the loaded beam, bracketed by interlacing.

    One root of `frequency_function` is sought between each pair of
    consecutive poles (and, when ``kappa = 0 < m``, between 0 and the first
    pole, the mode of the body bouncing on the beam); bare modes with a node
    at ``l0`` are added as they are.  Only eigenvalues below the last pole
    considered are kept (there the list is complete); ``N + 2`` bare
    wavenumbers give at least ``N`` of them (more are taken if not), so none
    of the first `n_modes` is missed, and each interval holds exactly one,
    so none is duplicated.

    Returns
    -------
    mu : ndarray, shape (n_modes,)
    node_mode : ndarray of bool, shape (n_modes,)
        True for bare modes with a node at ``l0``.
    sin_mu_l : ndarray, shape (n_modes,)
        ``sin(mu_j l)``, accurate to full relative precision even when
        ``mu_j`` lies within rounding of a bare pole.

    """
    p = params
    if int(n_modes) != n_modes or n_modes < 1:
        raise ParameterError('n_modes', n_modes, 'an integer >= 1')
    n_modes = int(n_modes)
    p = _without_negligible_body(p)
    if p.body_mass == 0 and p.spring_stiffness == 0:
        mu = np.arange(1, n_modes + 1) * np.pi / p.length
        return mu, np.ones(n_modes, dtype=bool), np.zeros(n_modes)
    n_bare = n_modes + 2
    while True:
        mu, node, sin_ml = _roots_below_last_pole(p, n_bare)
        if mu.size >= n_modes:
            return mu[:n_modes], node[:n_modes], sin_ml[:n_modes]
        n_bare *= 2         # only with many bare modes pinned by the body


def _without_negligible_body(params):
    """
    Zero a mass or spring too small to change any frequency in double precision.

    ``m / (rho l)`` or ``kappa l^3 / EI`` below 1e-14 shifts the frequencies by
    less than that relative amount; dropping it keeps denormal values (which
    overflow ``2 EI mu^3 / kappa``) out of the frequency function.
    """
    p = params
    m = 0.0 if p.body_mass < NEGLIGIBLE * p.linear_density * p.length else p.body_mass
    k = 0.0 if p.spring_stiffness * p.length ** 3 < NEGLIGIBLE * p.bending_stiffness \
        else p.spring_stiffness
    if m == p.body_mass and k == p.spring_stiffness:
        return p
    return dataclasses.replace(p, body_mass=m, spring_stiffness=k)


def _roots_below_last_pole(params, n_bare):
    """Every eigenvalue below the last pole among the first `n_bare` bare wavenumbers."""
    p = params
    poles, node_mu, body, merged = _poles(p, n_bare)
    top = poles[-1]
    lower = [0.0] if (p.spring_stiffness == 0) else []
    edges = np.concatenate([lower, poles])
    ns, deltas = [], []
    f = functools.partial(frequency_function, p)
    for lo, hi in zip(edges[:-1], edges[1:]):
        a = lo * (1 + POLE_OFFSET) if lo > 0 else hi * 1e-6
        b = hi * (1 - POLE_OFFSET)
        if lo > 0 and f(a) >= 0:
            n, d = _root_at_pole(p, lo, body, above=True)
        elif f(b) <= 0:
            n, d = _root_at_pole(p, hi, body, above=False)
        else:
            n, d = _split(p, brentq(f, a, b, xtol=1e-300,
                                    rtol=4 * np.finfo(float).eps, maxiter=4000))
        ns.append(float(n))
        deltas.append(float(d))
    ns, deltas = np.array(ns), np.array(deltas)
    node_mu = node_mu[node_mu < top]
    merged = merged[merged <= top]
    mu = np.concatenate([ns * np.pi / p.length + deltas, node_mu, merged])
    sin_ml = np.concatenate([_sin_mu_l(p, ns, deltas), np.zeros(node_mu.size + merged.size)])
    node = np.concatenate([np.zeros(ns.size, bool), np.ones(node_mu.size, bool),
                           np.zeros(merged.size, bool)])
    order = np.argsort(mu, kind='stable')
    return mu[order], node[order], sin_ml[order]


def solve_spectrum(params, n_modes):
    """
    Solve the spectral problem ``spectral`` for the first `n_modes` modes.

    Frequencies come from `wavenumbers`; shapes are normalised in the energy
    inner product by composite Gauss-Legendre quadrature, and signed so that
    ``W_j'(0) > 0``.

    Parameters
    ----------
    params : BeamParameters
        The beam.
    n_modes : int
        Number of modes ``N >= 1``.

    Returns
    -------
    Spectrum
        Frequencies and energy-normalised mode shapes.

    """
    p = params
    mu, node, sin_ml = wavenumbers(p, n_modes)
    omega = mu ** 2 * np.sqrt(p.bending_stiffness / p.linear_density)
    spec = Spectrum(p, omega, mu, node, sin_ml, np.ones_like(mu))
    norm_sq = np.empty_like(mu)
    for start in range(0, mu.size, NORM_CHUNK):   # bounded memory, grid sized per chunk
        part = slice(start, start + NORM_CHUNK)
        chunk = Spectrum(p, omega[part], mu[part], node[part], sin_ml[part],
                         np.ones(mu[part].size))
        x, w = quadrature_nodes(p, mu[part][-1])
        raw = chunk._raw(x, 0)
        at_body = chunk._raw(np.array([p.body_position]), 0)[:, 0]
        norm_sq[part] = p.linear_density * (raw ** 2) @ w + p.body_mass * at_body ** 2
    slope0 = spec._raw(np.array([0.0]), 1)[:, 0]
    sign = np.where(slope0 < 0, -1.0, 1.0)
    spec.scale = sign / np.sqrt(norm_sq)
    return spec
