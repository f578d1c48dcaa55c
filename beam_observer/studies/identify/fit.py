"""
The output-error fit: `identify` and its result, `Identification`.

Least squares on the log-parameters, continuation in the record's length,
standard errors from the Jacobian, undetermined directions named and left
at their start.
"""

from dataclasses import dataclass, field
import math
import time

from beam_observer.core.modal import build_system
from beam_observer.studies.identify.data import IdentifyError
from beam_observer.studies.identify.model import (_Projector, _values, DAMPING_START,
                                                  DEFAULT_FREE, FIT_MODES, forced_modes,
                                                  free_poles, model_of, start_values)
import numpy as np


#: A direction of the scaled Jacobian with a singular value below this fraction of the
#: largest is not determined by the data (finite-difference noise is ~1e-7).
RANK_TOLERANCE = 1e-5
#: ... nor one whose standard error exceeds this (in log units: 0.5 = a factor 1.6).
MAX_LOG_ERROR = 0.5
#: The residual is evaluated on at most this many samples (every k-th one: the model
#: itself runs at the full rate; docs/identify.md, "Speed").
MAX_SAMPLES = 15000
#: The search stays within this (log) distance of the start: a factor 2.
SEARCH_RANGE = math.log(2.0)
#: Continuation in the record's length: the first window (s), and the growth of each next.
FIRST_WINDOW = 2.0
WINDOW_GROWTH = 1.6
#: Correlations above this are reported.
CORRELATION_REPORT = 0.9


@dataclass
class Identification:
    """
    The result of `identify`.

    Attributes
    ----------
    names : tuple of str
        The free keys.
    start, value, stderr : ndarray
        Start values, identified values, standard errors (NaN where not
        identified; then ``value == start``).
    identified : ndarray of bool
    correlation : ndarray, shape (p, p)
    unidentified : list of str
        One line per parameter or combination the data cannot determine.
    warnings : list of str
    residual_rms, residual_rms_start : float
        Weighted residual RMS relative to the weighted output RMS, at the
        solution and at the start.
    weights : ndarray
        Per-output weights (1 / RMS of the measured output).
    modes, n_samples, dt, nfev, seconds, every
        Fitting model size, samples fitted, period (s), residual evaluations,
        time, and the thinning of the residual (every this many samples).

    """

    names: tuple
    start: np.ndarray
    value: np.ndarray
    stderr: np.ndarray
    identified: np.ndarray
    correlation: np.ndarray
    unidentified: list = field(default_factory=list)
    warnings: list = field(default_factory=list)
    residual_rms: float = float('nan')
    residual_rms_start: float = float('nan')
    weights: np.ndarray = None
    modes: int = FIT_MODES
    n_samples: int = 0
    dt: float = float('nan')
    nfev: int = 0
    seconds: float = 0.0
    every: int = 1

    def as_dict(self):
        """JSON-ready summary."""
        return {
            'parameters': [{'name': n, 'start': float(s), 'value': float(v),
                            'stderr': None if not np.isfinite(e) else float(e),
                            'identified': bool(i)}
                           for n, s, v, e, i in zip(self.names, self.start, self.value,
                                                    self.stderr, self.identified)],
            'correlations': [{'a': a, 'b': b, 'r': r} for a, b, r in self.correlations()],
            'unidentified': list(self.unidentified), 'warnings': list(self.warnings),
            'residual_rms': self.residual_rms, 'residual_rms_start': self.residual_rms_start,
            'modes': self.modes, 'samples': self.n_samples, 'dt': self.dt,
            'evaluations': self.nfev, 'seconds': self.seconds}

    def correlations(self, threshold=CORRELATION_REPORT):
        """``(name_a, name_b, r)`` for every pair with ``|r| > threshold``."""
        out = []
        for i in range(len(self.names)):
            for j in range(i + 1, len(self.names)):
                r = self.correlation[i, j]
                if np.isfinite(r) and abs(r) > threshold:
                    out.append((self.names[i], self.names[j], float(r)))
        return out

    def values(self):
        """``{key: identified value}`` of the identified keys (lists: by element key)."""
        return {n: float(v) for n, v, ok in zip(self.names, self.value, self.identified) if ok}

    def to_text(self):
        """Return the table the CLI prints."""
        lines = [f'{"parameter":<28} {"start":>14} {"identified":>16} {"std error":>11} '
                 f'{"change":>9}']
        for n, s, v, e, ok in zip(self.names, self.start, self.value, self.stderr,
                                  self.identified):
            change = f'{(v / s - 1) * 100:+8.3f}%' if s else ''
            err = f'{e:11.3g}' if ok else '   not ident.'
            lines.append(f'{n:<28} {s:14.7g} {v:16.10g} {err} {change}')
        for a, b, r in self.correlations():
            lines.append(f'correlation {a} ~ {b}: {r:+.3f}')
        for w in self.unidentified:
            lines.append(f'warning: {w}')
        for w in self.warnings:
            lines.append(f'warning: {w}')
        lines.append(f'residual RMS {self.residual_rms:.3e} of the outputs (start '
                     f'{self.residual_rms_start:.3e}); {self.modes} model modes, '
                     f'{self.n_samples} samples at {1 / self.dt:g} Hz, {self.nfev} evaluations, '
                     f'{self.seconds:.1f} s')
        return '\n'.join(lines)


class _Problem:
    """The weighted, projected output error as a function of log-parameters."""

    def __init__(self, record, values, free, modes, skip, every=1, stop=None):
        self.values, self.free, self.modes = values, tuple(free), modes
        self.dt = record.dt
        stop = record.t.size if stop is None else int(stop)
        self.u = np.asarray(record.u, float)[:stop]
        y = np.asarray(record.y, float)[:stop]
        first = int(round(skip / self.dt)) if skip else 0
        if first >= y.shape[0] - 2:
            raise IdentifyError(f'--skip {skip:g} s leaves no data ({record.duration:.3g} s '
                                'recorded)')
        self.first, self.every = first, int(every)
        self.used = np.arange(first, y.shape[0], self.every)     # the samples fitted
        y = y[self.used]
        rms = np.sqrt(np.mean((y - y.mean(axis=0)) ** 2, axis=0))
        self.weights = 1.0 / np.where(rms > 0, rms, 1.0)
        self.y = y * self.weights
        self.start = start_values(values, free)
        zero_ok = [k for k, v in zip(self.free, self.start) if v <= 0 and
                   k != 'beam.damping_ratio']
        if zero_ok:
            raise IdentifyError(f'{zero_ok[0]} starts at 0: give a start value > 0 in the '
                                'config (the fit works on its logarithm)')
        self.ref = np.where(self.start > 0, self.start, DAMPING_START)
        self.nfev = 0
        self.cache = {}

    def bounds(self):
        """Bounds of the log-parameters: `SEARCH_RANGE` about the start, zeta in (1e-6, 0.3)."""
        lo, hi = np.full(len(self.free), -SEARCH_RANGE), np.full(len(self.free), SEARCH_RANGE)
        for i, k in enumerate(self.free):
            if k == 'beam.damping_ratio':
                lo[i], hi[i] = math.log(1e-6 / self.ref[i]), math.log(0.3 / self.ref[i])
        return lo, hi

    def theta(self, x):
        return self.ref * np.exp(x)

    def model(self, x):
        beam, zeta = model_of(self.values, self.free, self.theta(x))
        if not 0 <= zeta < 1:
            raise ValueError('damping ratio out of range')
        system = build_system(beam, self.modes, self.values.get('output_model', 'paper'))
        return system, zeta

    def residual(self, x, full=False):
        key = tuple(np.round(np.asarray(x, float), 15))
        if not full and key in self.cache:
            return self.cache[key]
        self.nfev += 1
        try:
            system, zeta = self.model(x)
        except (ValueError, ArithmeticError):
            return np.full(self.y.size, 1e3)
        xi = forced_modes(system, zeta, self.dt, self.u)[self.used]
        res = self.y - (xi @ system.c1.T) * self.weights
        proj = _Projector(system.c1, self.weights,
                          free_poles(system.omega, zeta, self.dt * self.every), res.shape[0])
        res, coef = proj(res)
        if full:
            return res, coef, system, zeta
        out = res.ravel()
        if len(self.cache) > 64:
            self.cache.clear()
        self.cache[key] = out
        return out

    def jacobian(self, x, step=1e-6):
        """Central differences in the log-parameters."""
        cols = []
        for i in range(x.size):
            d = np.zeros_like(x)
            d[i] = step
            cols.append((self.residual(x + d) - self.residual(x - d)) / (2 * step))
        return np.column_stack(cols)

    def outputs(self, x):
        """Return what the model gives (unweighted, initial state fitted) at the used samples."""
        res, _, _, _ = self.residual(x, full=True)
        return self.y / self.weights - res / self.weights


def _combination(vec, names):
    """Return a singular vector as text: one name, or the names it mixes, with exponents."""
    v = vec / np.max(np.abs(vec))
    big = [i for i in range(v.size) if abs(v[i]) > 0.2]
    if len(big) == 1:
        return names[big[0]]
    return 'the product ' + ' '.join(f'{names[i]}^{v[i]:+.2f}' for i in big)


def identify(record, settings, free=DEFAULT_FREE, modes=FIT_MODES, skip=0.0, progress=None,
             max_nfev=200, every=None):
    """
    Estimate the free parameters from sampled inputs and outputs.

    Parameters
    ----------
    record : Record
        Checked data (`check_record`); ``u`` and ``y`` in the config's order.
    settings : Settings or dict
        The assumed model: ``beam.*``, ``output_model``, ``beam.damping_ratio``
        (0 when absent) as a flat dict of values (or anything with ``.values``).
    free : sequence of str
        The keys to identify (`DEFAULT_FREE`); list elements as
        ``beam.sensor_positions[i]``.  Every one must start ``> 0``
        (``beam.damping_ratio`` 0 starts the fit at `DAMPING_START`).
    modes : int
        Modes of the fitting model (`FIT_MODES`).
    skip : float
        Seconds at the start left out of the residual (the initial state is
        fitted anyway: a transient of modes beyond `modes` can be skipped).
    progress : callable, optional
        ``progress(text)`` after each stage.
    max_nfev : int
        Residual evaluations per least-squares stage.
    every : int, optional
        Fit every this many samples (the model runs at the full rate: only
        the residual is thinned); default the smallest that keeps at most
        `MAX_SAMPLES` samples.

    Returns
    -------
    Identification

    """
    from scipy.optimize import least_squares
    t0 = time.monotonic()
    values = _values(settings)
    free = tuple(free)
    p = len(free)
    say = progress or (lambda text: None)
    n_all = record.t.size
    first = int(round(skip / record.dt)) if skip else 0

    def problem(stop, names=free):
        n = stop - first
        return _Problem(record, values, names, modes, skip,
                        every or max(1, math.ceil(n / MAX_SAMPLES)), stop)

    def fit(prob, x, mask, lower, upper, tol):
        sol = least_squares(lambda a: prob.residual(_put(x, mask, a)), x[mask],
                            bounds=(lower[mask], upper[mask]), method='trf', x_scale=1.0,
                            max_nfev=max_nfev, diff_step=1e-7, xtol=tol, ftol=tol, gtol=tol)
        x = _put(x, mask, sol.x)
        say(f'identify: {(prob.used[-1] + 1 - first) * record.dt:7.3g} s of data, residual '
            f'{_rms(prob, x) / _norm(prob):.3e} of the outputs, {prob.nfev} evaluations, '
            f'{time.monotonic() - t0:.1f} s')
        return x, sol

    full = problem(n_all)
    r0 = full.residual(np.zeros(p))
    rms_start = float(np.sqrt(np.mean(r0 ** 2))) / _norm(full)
    lower, upper = full.bounds()
    # Continuation in the record's length: the output error of a lightly damped beam is
    # rippled in its frequencies (a phase error grows with time), so each window, 1.6x
    # longer than the last, starts inside the basin the previous one found.  The damping
    # ratio is free in these windows even when it is not in `free` (then a nuisance that
    # the final fit sets back to the config's value): a larger damping smooths the
    # ripples while the frequencies are still far off (without it a lossless beam's fit
    # from the config's values is lost in the first window).
    names = free if 'beam.damping_ratio' in free else free + ('beam.damping_ratio',)
    xc = np.zeros(len(names))
    for stop in _windows(record, first)[:-1]:
        prob = problem(stop, names)
        lo, hi = prob.bounds()
        xc, _ = fit(prob, xc, np.ones(len(names), bool), lo, hi, 1e-8)
    fixed = np.zeros(p, bool)
    unident, x = [], xc[:p].copy()
    for _ in range(p):
        mask = ~fixed
        x[fixed] = 0.0
        x, sol = fit(full, x, mask, lower, upper, 1e-10)
        # What the data determine, at the solution.
        jac = full.jacobian(x)[:, mask]
        r = full.residual(x)
        bad, lines = _undetermined(jac, r, [n for n, m in zip(free, mask) if m])
        if not bad:
            break
        unident += lines
        say('identify: ' + '; '.join(lines))
        idx = np.flatnonzero(mask)
        fixed[idx[bad]] = True
        if fixed.all():
            break
    mask = ~fixed
    jac = full.jacobian(x)
    r = full.residual(x)
    dof = max(1, r.size - int(mask.sum()) - 2 * modes)
    sigma2 = float(r @ r) / dof
    jr = jac[:, mask]
    cov = np.full((p, p), np.nan)
    if mask.any():
        cov[np.ix_(mask, mask)] = np.linalg.pinv(jr.T @ jr) * sigma2
    se_x = np.sqrt(np.maximum(np.diag(cov), 0.0))
    theta = np.where(mask, full.theta(x), full.start)
    with np.errstate(invalid='ignore', divide='ignore'):
        corr = cov / np.outer(se_x, se_x)
    stderr = np.where(mask, theta * se_x, np.nan)
    warnings = []
    rms = float(np.sqrt(np.mean(r ** 2))) / _norm(full)
    at_bound = [free[i] for i in np.flatnonzero(mask)
                if min(abs(x[i] - lower[i]), abs(x[i] - upper[i])) < 1e-6]
    if at_bound:
        warnings.append(f'{", ".join(at_bound)} stopped at the bound of the search '
                        f'(a factor {math.exp(SEARCH_RANGE):g} from the start): the model or '
                        'the data are wrong')
    if not sol.success:
        warnings.append(f'the fit stopped before converging ({sol.message})')
    res = Identification(free, full.start, theta, stderr, mask, corr, unident, warnings,
                         rms, rms_start, full.weights, modes, full.y.shape[0], full.dt,
                         full.nfev, time.monotonic() - t0, full.every)
    res.problem, res.x = full, x
    return res


def _norm(prob):
    return float(np.sqrt(np.mean(prob.y ** 2)))


def _windows(record, first):
    """Stop indices of the continuation: from `FIRST_WINDOW` periods of mode 1, x1.6 each."""
    n = record.t.size
    stops = []
    stop = first + max(50, int(round(FIRST_WINDOW / record.dt)))
    while stop < n:
        stops.append(stop)
        stop = first + int(round((stop - first) * WINDOW_GROWTH))
    return stops + [n]


def _put(x, mask, a):
    out = np.array(x, float)
    out[mask] = a
    return out


def _rms(prob, x):
    r = prob.residual(x)
    return float(np.sqrt(np.mean(r ** 2)))


def _undetermined(jac, r, names):
    """
    Find the parameters the data do not determine: ``(indices to fix, one line each)``.

    A right singular vector of the Jacobian (in the log-parameters) whose
    singular value is below `RANK_TOLERANCE` of the largest, or whose
    standard error (residual RMS / singular value) exceeds `MAX_LOG_ERROR`,
    is named (`_combination`); its largest component is fixed at its start.
    """
    if jac.shape[1] == 0:
        return [], []
    _, s, vt = np.linalg.svd(jac, full_matrices=False)
    sigma = float(np.sqrt(np.mean(r ** 2)))
    bad, lines = [], []
    for k in range(s.size):
        rel = s[k] / s[0] if s[0] > 0 else 0.0
        err = sigma / s[k] if s[k] > 0 else float('inf')
        if rel < RANK_TOLERANCE or err > MAX_LOG_ERROR:
            order = np.argsort(-np.abs(vt[k]))
            pick = next(int(i) for i in order if int(i) not in bad)
            bad.append(pick)
            why = (f'its singular value is {rel:.1e} of the largest' if rel < RANK_TOLERANCE
                   else f'its standard error is {err:.2g} in the logarithm')
            lines.append(f'{_combination(vt[k], list(names))} is not determined by the data '
                         f'({why}): {names[pick]} left at its start value')
    return bad, lines
