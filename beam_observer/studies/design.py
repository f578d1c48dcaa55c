"""
Gain design: per-output gains ``gamma_s`` that maximise the decay rate of ``||e||``.

The observer gain is ``F = C^T Gamma`` (equation ``obsmatr``); Theorem 1 holds
for every ``gamma_s > 0`` but says nothing about the rate.  Here the rate
``sigma(gamma) = -max Re lambda(A - F C)`` (or ``-ln rho / h`` of the
``sampled`` map) is maximised over ``log gamma`` in a box, by Nelder-Mead
from several starts, each polished by a restart.  ``sigma`` is the minimum
over eigenvalues of their damping, so it is continuous but not smooth (kinks
where the limiting eigenvalue changes, square-root peaks at critical
damping): a derivative-free method is the honest choice.

The rate is not monotone in ``gamma``: for small gains each eigenvalue moves
by ``-gamma sum_s c_sj^2 / 2`` (first-order perturbation of ``i omega_j``);
for large gains the measured combinations ``C1 xi`` are pinned to zero and
the remaining eigenvalues tend to the undamped ones of the constrained
system, with damping of order ``1 / gamma``.  See ``docs/gains.md``.
"""

from dataclasses import dataclass

from beam_observer.core.errors import ParameterError
from beam_observer.core.paper import PAPER_GAMMA
from beam_observer.studies.atlas import slowest_eigenvalue
import numpy as np
from scipy.optimize import minimize, minimize_scalar

BOUNDS = (1e-4, 1e5)


@dataclass(frozen=True)
class TuneResult:
    """
    Outcome of `tune_gains`.

    Attributes
    ----------
    gains : ndarray, shape (r,)
        The tuned ``gamma_s``, rounded to 8 significant digits.
    rate : float
        ``sigma`` (1/s) with `gains`.
    slowest_mode : int
        The mode that limits `rate`.
    uniform_gamma, uniform_rate : float
        The best single gamma for every output, and its rate.
    paper_rate : float
        The rate with ``gamma_s = 6`` (the paper's middle gain).
    starts : tuple of (ndarray, float)
        Every start's result (gains, rate), best first.
    evaluations : int
        Rate evaluations used.

    """

    gains: np.ndarray
    rate: float
    slowest_mode: int
    uniform_gamma: float
    uniform_rate: float
    paper_rate: float
    starts: tuple
    evaluations: int


def _rate_function(system, method, dt, lo, hi):
    count = [0]

    def rate(log_gamma):
        count[0] += 1
        gamma = np.exp(np.clip(log_gamma, lo, hi))
        return slowest_eigenvalue(system, gamma, method, dt).rate

    return rate, count


def best_uniform_gamma(system, method='exact', dt=None, bounds=BOUNDS, points=46):
    """
    Return the single gain ``gamma`` (all outputs) that maximises the rate, and the rate.

    A log grid of `points` values over `bounds`, then a bounded scalar search
    around the best grid point.

    Parameters
    ----------
    system : ModalSystem
        The truncated model.
    method : {'exact', 'sampled'}
        Continuous error ``error`` or the ``sampled`` map.
    dt : float, optional
        ``h`` (s) for ``sampled``.
    bounds : (float, float)
        Search box for gamma.
    points : int
        Grid size.

    Returns
    -------
    gamma, rate : float
        The best uniform gain and ``sigma`` (1/s).

    """
    lo, hi = np.log(bounds[0]), np.log(bounds[1])
    rate, _ = _rate_function(system, method, dt, lo, hi)
    r = system.n_outputs
    grid = np.linspace(lo, hi, points)
    values = np.array([rate(np.full(r, x)) for x in grid])
    i = int(np.argmax(values))
    a, b = grid[max(i - 1, 0)], grid[min(i + 1, points - 1)]
    res = minimize_scalar(lambda x: -rate(np.full(r, x)), bounds=(a, b), method='bounded',
                          options={'xatol': 1e-6})
    if -res.fun >= values[i]:
        return float(np.exp(res.x)), float(-res.fun)
    return float(np.exp(grid[i])), float(values[i])


def tune_gains(system, method='exact', dt=None, starts=8, seed=0, bounds=None,
               max_evaluations=None, progress=None):
    """
    Maximise the decay rate of ``||e||`` over per-output gains ``gamma_s``.

    Maximises the spectral abscissa of ``error`` with ``F`` from ``obsmatr``
    (``method='exact'``) or the rate of the ``sampled`` map (``'sampled'``)
    over ``log gamma``.  Starts: the best uniform gain, ``gamma = 6``, the best
    uniform gain rescaled per output by ``1 / ||c_s||^2`` (which equalises the
    first-order damping each output contributes, ``gamma_s ||c_s||^2``), and
    random log-uniform points within two decades of the rescaled start.  Each
    start runs Nelder-Mead; the best result is polished by a restart.

    Parameters
    ----------
    system : ModalSystem
        The truncated model.
    method : {'exact', 'sampled'}
        Which error dynamics to speed up.
    dt : float, optional
        ``h`` (s), required for ``sampled``.
    starts : int
        Number of starts (at least the three deterministic ones).
    seed : int
        Seed of the random starts.
    bounds : (float, float), optional
        Box for every ``gamma_s``; by default, per output, four decades beyond
        the best uniform gain and the rescaled start (outputs in different
        units need gains of different size).
    max_evaluations : int, optional
        Rate evaluations per Nelder-Mead run (default ``200 r``).
    progress : callable, optional
        Called with the fraction of starts done.

    Returns
    -------
    TuneResult
        Tuned gains and the rates to compare with.

    """
    if method == 'sampled' and (dt is None or not dt > 0):
        raise ParameterError('dt', dt, 'a step > 0 s')
    r = system.n_outputs
    g_uniform, rate_uniform = best_uniform_gamma(system, method, dt)
    scale = np.sum(system.c1 ** 2, axis=1)
    if not np.all(scale > 0):
        raise ParameterError('C1', '-', 'every output sees some mode (a zero row has no gain)')
    scale = scale / np.exp(np.mean(np.log(scale)))
    x_uniform = np.full(r, np.log(g_uniform))
    x_scaled = x_uniform - np.log(scale)
    if bounds is None:
        lo = np.maximum(np.minimum(x_uniform, x_scaled) - 4 * np.log(10), np.log(1e-12))
        hi = np.minimum(np.maximum(x_uniform, x_scaled) + 4 * np.log(10), np.log(1e12))
    else:
        if not (0 < bounds[0] < bounds[1] and np.all(np.isfinite(bounds))):
            raise ParameterError('bounds', bounds, '0 < lo < hi')
        lo, hi = np.full(r, np.log(bounds[0])), np.full(r, np.log(bounds[1]))
    rate, count = _rate_function(system, method, dt, lo, hi)
    rate_paper = slowest_eigenvalue(system, np.full(r, PAPER_GAMMA), method, dt).rate
    points = [x_uniform, np.full(r, np.log(PAPER_GAMMA)), x_scaled]
    rng = np.random.default_rng(seed)
    while len(points) < max(starts, 3):
        points.append(x_scaled + rng.uniform(-2, 2, r) * np.log(10))
    box = list(zip(lo, hi))
    options = {'xatol': 1e-7, 'fatol': 1e-12, 'maxfev': max_evaluations or 200 * r,
               'adaptive': r > 3}

    def run(x0):
        res = minimize(lambda v: -rate(v), np.clip(x0, lo, hi), method='Nelder-Mead',
                       bounds=box, options=options)
        return np.clip(res.x, lo, hi), -res.fun

    results = []
    for i, x0 in enumerate(points):
        results.append(run(x0))
        if progress is not None:
            progress((i + 1) / (len(points) + 1))
    results.sort(key=lambda t: -t[1])
    if results[0][1] < rate_uniform:     # Nelder-Mead never leaves a start for worse
        results.insert(0, (x_uniform, rate_uniform))
    polished = run(results[0][0])
    if polished[1] >= results[0][1]:
        results.insert(0, polished)
    if progress is not None:
        progress(1.0)
    gains = np.array([float(f'{g:.8g}') for g in np.exp(results[0][0])])
    best = slowest_eigenvalue(system, gains, method, dt)
    return TuneResult(gains, best.rate, best.slowest_mode, g_uniform, rate_uniform, rate_paper,
                      tuple((np.exp(x), v) for x, v in results), count[0])


def yaml_snippet(result, system, method, dt=None):
    """
    Return the ``observer.gains`` entry of ``config/beam.yaml`` for `result`, with a comment.

    Parameters
    ----------
    result : TuneResult
        From `tune_gains`.
    system : ModalSystem
        The system it was tuned for.
    method : str
        ``exact`` or ``sampled``.
    dt : float, optional
        ``h`` of ``sampled``.

    Returns
    -------
    str
        A ROS 2 parameter-file fragment.

    """
    how = 'continuous error' if method == 'exact' else f'sampled, h = {dt:g} s'
    gains = ', '.join(f'{g:.8g}' for g in result.gains)
    return (f'# beam-observer tune: N = {system.n_modes}, output_model = '
            f'{system.output_model}, {how}\n'
            f'# decay rate of ||e||: {result.rate:.6g} 1/s tuned (limiting mode '
            f'{result.slowest_mode}), {result.uniform_rate:.6g} 1/s best uniform gamma = '
            f'{result.uniform_gamma:.6g}, {result.paper_rate:.6g} 1/s gamma = {PAPER_GAMMA:g}\n'
            '/**:\n'
            '  ros__parameters:\n'
            '    observer:\n'
            f'      gains: [{gains}]   # {", ".join(system.output_names)}\n')
