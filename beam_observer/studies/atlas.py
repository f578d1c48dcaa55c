"""
Decay-rate atlas: the rate of ``||e||`` over grids of mode counts ``N`` and gains ``gamma``.

Two error maps (the exact error ``e(t)`` itself is `beam_observer.studies.analysis`):

- continuous (``error``): ``e' = (A - F C) e``, rate ``-max Re lambda``;
- ``method: sampled`` at step ``h``: ``e_{k+1} = exp(A h) (I + h C^T Gamma
  C)^{-1} e_k``, rate ``-ln rho / h``.

Both perturb the conservative ``A`` by the rank-``r`` term ``C^T Gamma C``, so
every eigenvalue is a root of an ``r x r`` secular determinant (the
Weinstein-Aronszajn identity ``det(I + X Y) = det(I + Y X)``):

continuous
    ``det(I + Gamma^1/2 C1 D(lambda) C1^T Gamma^1/2) = 0``,
    ``D = diag(lambda / (lambda^2 + omega_j^2))``;
sampled
    ``det(I + W C1 Phi(mu) C1^T) = 0``, ``W = ((h Gamma)^{-1} + C1 C1^T)^{-1}``,
    ``Phi = diag((mu cos(omega_j h) - 1) / ((mu - e^{i omega_j h}) (mu - e^{-i omega_j
    h})))``.

The dense eigenvalues of the ``2N x 2N`` map are only starting points: with
``output_model: paper`` the entries of ``A - F C`` grow like ``gamma j^4``
(about 3e11 at N = 200) and a backward-stable dense solver then misplaces the
slowest real part by up to ``eps ||A - F C||``, about 1e-4 1/s, comparable
with the rate itself (2e-4 1/s at N = 200, gamma = 6).  Each candidate is
polished by Newton's method on the secular determinant, whose terms are
evaluated in factored form ``(lambda - i omega_j)(lambda + i omega_j)``, so the
real part keeps its relative accuracy.  The eigenvector, and with it the mode
that limits the rate, follows from the null vector of the ``r x r`` matrix.
The continuous secular determinant and Newton's method are shared with
`beam_observer.studies.analysis.exact_error` (`beam_observer.core.secular`).

The system is built once at ``N_max`` and truncated
(`ModalSystem.truncated`): the first ``N`` modes of a longer spectrum are
the ``N``-mode system.
"""

from dataclasses import dataclass, field
import math

from beam_observer.core.errors import ParameterError
from beam_observer.core.modal import build_system, validate_gains
from beam_observer.core.observer import injection_matrix
from beam_observer.core.secular import (
    continuous_secular, error_modes, newton, null_vector, polish_continuous)
import numpy as np

METHODS = ('exact', 'sampled')
# Candidates polished per solve: the slowest ones, and any within the dense
# solver's error band of the slowest.
MIN_CANDIDATES = 8
BAND_FACTOR = 64.0
# A sampled eigenvalue this close to a pole e^{+-i omega_j h} (|mu| <= 1) is taken to be
# the pole itself: mode j's label is then read from the pole, not from the secular
# weights, which are 0/0 there (pathological steps, h = k pi / omega_j).
POLE_TOL = 1e-9


@dataclass(frozen=True)
class SlowestEigenvalue:
    """
    The eigenvalue that limits the decay of ``||e||``.

    Attributes
    ----------
    rate : float
        ``sigma`` (1/s), ``||e(t)|| ~ exp(-sigma t)``.
    eigenvalue : complex
        Continuous: ``lambda`` of ``A - F C``; sampled: ``log(mu) / h``.
    slowest_mode : int
        1-based index of the mode that carries most of the eigenvector's
        ``|xi_j|^2 + |eta_j|^2``.
    dense_rate : float
        The rate from the dense eigenvalues alone (before Newton).
    refined : bool
        Whether Newton converged for the slowest candidate.

    """

    rate: float
    eigenvalue: complex
    slowest_mode: int
    dense_rate: float
    refined: bool


# -- the two error maps, structured ------------------------------------------
def sampled_error_map(system, gains, dt):
    """
    Dense one-step error map of ``method: sampled``, built from the rotations.

    ``M = exp(A h) (I + h C^T Gamma C)^{-1}``: the implicit injection step
    (``I - K C1`` on ``xi``, `injection_matrix`) followed by one rotation by
    ``omega_j h`` per mode.  The one home of this matrix (the tests check it
    against ``expm(A h)`` times the injection).

    Returns ``M`` (shape ``(2N, 2N)``, ordered ``(xi, eta)``) of the model
    `system` with the gains `gains` (``gamma_s > 0``) at the step `dt` (s).

    """
    gamma = validate_gains(gains, system.n_outputs)
    n = system.n_modes
    theta = system.omega * dt
    c, s = np.cos(theta), np.sin(theta)
    p = np.eye(n) - injection_matrix(system.c1, gamma, dt) @ system.c1
    m = np.zeros((2 * n, 2 * n))
    m[:n, :n] = c[:, None] * p
    m[:n, n:] = np.diag(s)
    m[n:, :n] = -s[:, None] * p
    m[n:, n:] = np.diag(c)
    return m


def _unseen(system):
    """0-based modes with ``c_sj = 0`` for every output (eigenvalue ``i omega_j`` exactly)."""
    return np.flatnonzero(~np.any(system.c1 != 0, axis=0))


def _continuous(system, gamma):
    omega, c1 = system.omega, system.c1
    g = np.sqrt(gamma)[:, None] * c1
    generator = system.error_generator(gamma)
    values = np.linalg.eigvals(generator)
    dense_rate = float(-values.real.max())
    unseen = _unseen(system)
    if unseen.size:
        j = int(unseen[0])
        return SlowestEigenvalue(0.0, complex(0.0, omega[j]), j + 1, dense_rate, True)
    upper = values[values.imag >= 0]
    order = np.argsort(-upper.real)
    band = BAND_FACTOR * np.finfo(float).eps * np.abs(generator).sum(0).max()
    keep = order[:MIN_CANDIDATES]
    keep = np.union1d(keep, np.flatnonzero(upper.real >= upper.real.max() - band))
    # A step that wandered far from its dense start found another root: the start is kept.
    lam, ok = polish_continuous(omega, g, upper[keep])
    i = int(np.argmax(lam.real))
    best = lam[i]
    mat, _ = continuous_secular(omega, g)[0](np.array([best]))
    a = null_vector(mat)[0]
    xi = -(best / ((best - 1j * omega) * (best + 1j * omega))) * (g.T @ a)
    weight = np.abs(xi) ** 2 * (1.0 + omega ** 2 / max(abs(best), 1e-300) ** 2)
    return SlowestEigenvalue(float(-best.real), complex(best), int(np.argmax(weight)) + 1,
                             dense_rate, bool(ok[i]))


def mode_dampings(system, gains):
    """
    Damping ``-Re lambda`` of every eigenvalue of ``A - F C`` (``error``), polished.

    The eigenvalues of `beam_observer.core.secular.error_modes` (all in the
    upper half-plane refined on the secular determinant, see the module
    docstring).  This is the
    spectrum behind the rate: the rate is the smallest damping.

    Parameters
    ----------
    system : ModalSystem
        The truncated model.
    gains : sequence of float
        ``gamma_s > 0``.

    Returns
    -------
    ndarray of complex
        The eigenvalues with ``Im >= 0``, sorted by ``Im``.

    """
    lam = error_modes(system, gains).eigenvalues
    return lam[np.argsort(lam.imag)]


def _sampled(system, gamma, dt):
    omega, c1 = system.omega, system.c1
    values = np.linalg.eigvals(sampled_error_map(system, gamma, dt))
    mod = np.abs(values)
    dense_rate = float(-np.log(mod.max()) / dt)
    theta = omega * dt
    cos = np.cos(theta)
    ep, em = np.exp(1j * theta), np.exp(-1j * theta)
    unseen = _unseen(system)
    if unseen.size:
        j = int(unseen[0])
        return SlowestEigenvalue(0.0, complex(0.0, omega[j]), j + 1, dense_rate, True)
    w = np.linalg.inv(np.diag(1.0 / (dt * gamma)) + c1 @ c1.T)
    wc = w @ c1
    upper = values[values.imag >= 0]
    order = np.argsort(-np.abs(upper))
    band = BAND_FACTOR * np.finfo(float).eps
    keep = np.union1d(order[:MIN_CANDIDATES],
                      np.flatnonzero(np.abs(upper) >= np.abs(upper).max() - band))
    start = upper[keep]
    r = c1.shape[0]

    def evaluate(mu):
        mu = mu[:, None]
        a, b = mu - ep, mu - em
        num = mu * cos - 1.0
        phi = num / (a * b)
        dphi = (cos * a * b - num * (a + b)) / (a * b) ** 2
        mat = np.eye(r) + np.einsum('sj,mj,tj->mst', wc, phi, c1)
        return mat, np.einsum('sj,mj,tj->mst', wc, dphi, c1)

    def pole_of(mu):
        poles = np.concatenate([ep, em])
        return poles[np.argmin(np.abs(mu[:, None] - poles), axis=1)]

    mu, ok = newton(evaluate, start, pole_of, lambda z: np.ones(z.shape))
    far = ~np.isfinite(mu) | (np.abs(mu - start) > 1e-6)
    mu = np.where(far, start, mu)
    ok = ok & ~far
    i = int(np.argmax(np.abs(mu)))
    best = mu[i]
    poles = np.concatenate([ep, em])
    at_pole = np.abs(best - poles)
    if at_pole.min() <= POLE_TOL:
        # The eigenvalue is a pole e^{+-i omega_j h} of the secular function: mode j's
        # velocity is never corrected (its injection vanishes over the step), so the
        # eigenvector lies in mode j's own plane and the secular weights (0/0) say nothing.
        mode = int(np.argmin(at_pole)) % omega.size + 1
        return SlowestEigenvalue(float(-np.log(abs(best)) / dt), complex(np.log(best) / dt),
                                 mode, dense_rate, bool(ok[i]))
    mat, _ = evaluate(np.array([best]))
    bvec = null_vector(mat)[0]
    den = (best - ep) * (best - em)
    f = c1.T @ bvec
    weight = (np.abs((best * cos - 1.0) / den) ** 2
              + np.abs(best * np.sin(theta) / den) ** 2) * np.abs(f) ** 2
    return SlowestEigenvalue(float(-np.log(abs(best)) / dt), complex(np.log(best) / dt),
                             int(np.argmax(weight)) + 1, dense_rate, bool(ok[i]))


def slowest_eigenvalue(system, gains, method='exact', dt=None):
    """
    Decay rate of ``||e||`` and the limiting mode, polished on the secular determinant.

    Implements the spectral abscissa of ``error`` (``A - F C`` with ``F``
    from ``obsmatr``) or the spectral radius of the ``sampled`` map; see the
    module docstring.  The one implementation of the decay rate: ``beam-observer
    decay``, ``decay --atlas``, ``tune`` and ``noise`` all call it.  The
    dense eigenvalues are only its starting points (``dense_rate``).

    Parameters
    ----------
    system : ModalSystem
        The truncated model.
    gains : sequence of float
        ``gamma_s > 0``, one per output.
    method : {'exact', 'sampled'}
        ``exact``: the continuous error ``error``; ``sampled``: the map at `dt`.
    dt : float, optional
        ``h`` (s), required for ``sampled``.

    Returns
    -------
    SlowestEigenvalue
        Rate, eigenvalue, limiting mode.

    """
    gamma = validate_gains(gains, system.n_outputs)
    if method == 'exact':
        return _continuous(system, gamma)
    if method != 'sampled':
        raise ParameterError('method', method, ' or '.join(METHODS))
    if dt is None or not (np.isfinite(dt) and dt > 0):
        raise ParameterError('dt', dt, 'a step > 0 s')
    return _sampled(system, gamma, float(dt))


# -- the atlas ----------------------------------------------------------------
@dataclass
class Atlas:
    """
    Decay rates over ``output_models x methods x modes x gammas``.

    Attributes
    ----------
    modes : ndarray of int, shape (nN,)
        ``N`` values.
    gammas : ndarray, shape (nG,)
        Uniform gains (each applies to every output).
    output_models, methods : tuple of str
        Axes 0 and 1 of the arrays.
    dt : float
        ``h`` of the ``sampled`` method (s).
    rate, dense_rate : ndarray, shape (n_models, n_methods, nN, nG)
        ``sigma`` (1/s), polished and dense-only.
    slowest_mode : ndarray of int, same shape
        1-based limiting mode.
    eigenvalue : ndarray of complex, same shape
        The limiting (continuous-equivalent) eigenvalue.
    refined : ndarray of bool, same shape
        Whether Newton converged.
    seconds : float
        Wall time of the computation.

    """

    modes: np.ndarray
    gammas: np.ndarray
    output_models: tuple
    methods: tuple
    dt: float
    rate: np.ndarray
    dense_rate: np.ndarray
    slowest_mode: np.ndarray
    eigenvalue: np.ndarray
    refined: np.ndarray
    seconds: float = 0.0
    fits: dict = field(default_factory=dict)

    def rows(self):
        """Yield one dict per point (the CSV rows)."""
        for a, model in enumerate(self.output_models):
            for b, method in enumerate(self.methods):
                for i, n in enumerate(self.modes):
                    for k, g in enumerate(self.gammas):
                        ev = self.eigenvalue[a, b, i, k]
                        yield {'output_model': model, 'method': method,
                               'dt': self.dt if method == 'sampled' else '',
                               'modes': int(n), 'gamma': float(g),
                               'rate': float(self.rate[a, b, i, k]),
                               'rate_e_norm_sq': 2 * float(self.rate[a, b, i, k]),
                               'slowest_mode': int(self.slowest_mode[a, b, i, k]),
                               'eig_real': ev.real, 'eig_imag': ev.imag,
                               'dense_rate': float(self.dense_rate[a, b, i, k]),
                               'refined': bool(self.refined[a, b, i, k])}


def log_grid(spec):
    """
    Parse a gain grid: items ``LO:HI:COUNT`` (log-spaced, ends included) and numbers.

    Parameters
    ----------
    spec : str or sequence of float
        ``'0.1:100:10'``, ``'0.1:100:10,0.8,6,12'``, ``'0.8 6 12'`` or ``[0.8, 6, 12]``.

    Returns
    -------
    ndarray
        Sorted unique gains ``> 0``.

    """
    try:
        if isinstance(spec, str):
            parts = []
            for item in spec.replace(',', ' ').split():
                if ':' in item:
                    lo, hi, count = item.split(':')
                    lo, hi, count = float(lo), float(hi), int(count)
                    if not (0 < lo < hi and count >= 2):
                        raise ValueError
                    parts.extend(np.geomspace(lo, hi, count))
                else:
                    parts.append(float(item))
            values = np.array(parts)
        else:
            values = np.asarray(spec, dtype=float).reshape(-1)
    except ValueError:
        raise ParameterError('spec', spec, 'LO:HI:COUNT or numbers > 0') from None
    if values.size == 0 or not np.all(np.isfinite(values)) or np.any(values <= 0):
        raise ParameterError('spec', spec, 'LO:HI:COUNT or numbers > 0')
    return np.unique(values)


def decay_atlas(params, modes, gammas, dt, output_models=('paper', 'physical'),
                methods=METHODS, progress=None):
    """
    Compute the decay rate of ``||e||`` on a grid (one spectrum per output model).

    Parameters
    ----------
    params : BeamParameters
        The beam.
    modes : sequence of int
        ``N`` values ``>= 1``; the spectrum is solved once at their maximum.
    gammas : sequence of float
        Uniform gains ``> 0``.
    dt : float
        ``h`` (s) of the ``sampled`` method.
    output_models : sequence of str
        ``paper`` and/or ``physical``.
    methods : sequence of str
        ``exact`` and/or ``sampled``.
    progress : callable, optional
        Called with the fraction done now and then.

    Returns
    -------
    Atlas
        The rates, limiting modes and eigenvalues.

    """
    import time
    modes = np.asarray(sorted({int(n) for n in modes}))
    if modes.size == 0 or modes[0] < 1:
        raise ParameterError('modes', list(modes), 'N >= 1')
    gammas = np.asarray(gammas, dtype=float)
    for m in methods:
        if m not in METHODS:
            raise ParameterError('methods', m, ' or '.join(METHODS))
    if 'sampled' in methods and not (np.isfinite(dt) and dt > 0):
        raise ParameterError('dt', dt, 'a step > 0 s')
    shape = (len(output_models), len(methods), modes.size, gammas.size)
    rate, dense = np.empty(shape), np.empty(shape)
    mode = np.zeros(shape, int)
    eig = np.empty(shape, complex)
    refined = np.zeros(shape, bool)
    # Work grows like N^3: report progress by that measure.
    work = (modes.astype(float) ** 3).sum() * len(output_models) * len(methods) * gammas.size
    done = 0.0
    start = time.monotonic()
    for a, model in enumerate(output_models):
        full = build_system(params, int(modes[-1]), model)
        for i, n in enumerate(modes):
            system = full.truncated(int(n))
            for b, method in enumerate(methods):
                for k, g in enumerate(gammas):
                    s = slowest_eigenvalue(system, np.full(system.n_outputs, g), method, dt)
                    rate[a, b, i, k], dense[a, b, i, k] = s.rate, s.dense_rate
                    mode[a, b, i, k], eig[a, b, i, k] = s.slowest_mode, s.eigenvalue
                    refined[a, b, i, k] = s.refined
                done += float(n) ** 3 * gammas.size
                if progress is not None:
                    progress(done / work)
    return Atlas(modes, gammas, tuple(output_models), tuple(methods), float(dt), rate, dense,
                 mode, eig, refined, time.monotonic() - start)


# -- power-law fit --------------------------------------------------------------
@dataclass(frozen=True)
class PowerLawFit:
    """
    ``rate ~ prefactor * N^exponent`` fitted by least squares in log-log.

    Attributes
    ----------
    exponent, stderr : float
        Fitted slope and its standard error.
    prefactor : float
        ``exp`` of the intercept.
    n_lo, n_hi : int
        The range of ``N`` the fit is valid on (see `fit_power_law`).
    max_factor : float
        Largest ratio between data and fit inside the range (``>= 1``).
    points : int
        Number of ``N`` values in the range.
    local : tuple of (int, int, float)
        Slopes over the octaves ``[N_max / 2^(k+1), N_max / 2^k]`` (the
        local exponent), smallest ``N`` first.

    """

    exponent: float
    stderr: float
    prefactor: float
    n_lo: int
    n_hi: int
    max_factor: float
    points: int
    local: tuple = ()


def _lstsq(x, y):
    a = np.vstack([x, np.ones_like(x)]).T
    coef, *_ = np.linalg.lstsq(a, y, rcond=None)
    resid = y - a @ coef
    dof = max(x.size - 2, 1)
    s2 = resid @ resid / dof
    cov = s2 * np.linalg.inv(a.T @ a)
    return coef, resid, float(np.sqrt(cov[0, 0]))


def fit_power_law(modes, rates, tolerance=1.5, n_min=8):
    """
    Fit ``rate = a N^p`` on the widest tail range where a power law holds.

    The range is ``[N_lo, N_max]`` with the smallest ``N_lo >= n_min`` (and
    ``N_lo <= N_max / 2``) such that every point lies within a factor
    `tolerance` of the fit.  When no such range exists, the fit over
    ``[N_max / 2, N_max]`` is returned and its ``max_factor`` says how poor
    it is.

    Parameters
    ----------
    modes : sequence of int
        ``N`` values.
    rates : sequence of float
        The rates at those ``N`` (> 0).
    tolerance : float
        Largest accepted ratio data / fit.
    n_min : int
        Smallest ``N`` considered (the first few modes are not asymptotic).

    Returns
    -------
    PowerLawFit
        Exponent, error, range and the local slopes.

    """
    n = np.asarray(modes, dtype=float)
    r = np.asarray(rates, dtype=float)
    good = (r > 0) & np.isfinite(r)
    n, r = n[good], r[good]
    x, y = np.log(n), np.log(r)
    n_max = n.max()
    starts = [v for v in n if n_min <= v <= n_max / 2] or [n[max(0, n.size // 2 - 1)]]
    chosen = None
    for lo in starts:
        sel = n >= lo
        if sel.sum() < 3:
            continue
        coef, resid, se = _lstsq(x[sel], y[sel])
        factor = float(np.exp(np.abs(resid).max()))
        if factor <= tolerance:
            chosen = (lo, coef, se, factor, int(sel.sum()))
            break
    if chosen is None:
        lo = starts[-1]
        sel = n >= lo
        coef, resid, se = _lstsq(x[sel], y[sel])
        chosen = (lo, coef, se, float(np.exp(np.abs(resid).max())), int(sel.sum()))
    lo, coef, se, factor, points = chosen
    local = []
    b = n_max
    while b / 2 >= max(1.0, n.min()):
        sel = (n >= b / 2) & (n <= b)
        if sel.sum() >= 2:
            c = np.polyfit(x[sel], y[sel], 1)
            local.insert(0, (int(np.ceil(b / 2)), int(b), float(c[0])))
        b /= 2
    return PowerLawFit(float(coef[0]), se, float(math.exp(coef[1])), int(lo), int(n_max),
                       factor, points, tuple(local))
