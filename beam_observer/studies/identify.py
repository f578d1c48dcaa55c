"""
Identification of the beam's parameters from recorded inputs and outputs (issue 21).

Output-error least squares on the package's exact sampled-data model: for
trial parameters the modal system of `beam_observer.core.modal.build_system`
(`FIT_MODES` modes by default) is advanced by the exact zero-order-hold
flow with modal damping ``2 zeta omega_j`` (the map of
`beam_observer.core.plant.DampedFlow`, written here as one second-order
filter per mode), the initial modal state is fitted linearly at every trial
(variable projection: it enters linearly), and the weighted residual between
the measured and modelled outputs is minimised over the logarithms of the
free parameters by `scipy.optimize.least_squares`.  Standard errors come
from the Jacobian at the solution, ``(J^T J)^-1`` times the residual
variance; a direction of the scaled Jacobian that the data do not determine
is named and left at its start value.  The data checks (`check_record`) turn
bad data into one line (`IdentifyError`).  The method, what each parameter
is identified from and what cannot be identified: ``docs/identify.md``.

This module imports the core only (no ROS, no settings): the bag reading is
the CLI's (``beam-observer identify``), the CSV reading is `read_csv`.
"""

from dataclasses import dataclass, field, replace
import math
import time

from beam_observer.core.beam import BeamParameters
from beam_observer.core.modal import build_system
import numpy as np

DEFAULT_FREE = ('beam.bending_stiffness', 'beam.linear_density', 'beam.body_mass',
                'beam.spring_stiffness', 'beam.damping_ratio')
#: Modes of the fitting model.  Curvature outputs converge slowly in the modes (the
#: static curvature of mode j falls as 1 / j^2): 60 modes (to 12 kHz on the default
#: beam) keep the truncation bias of the identified values below 1e-5 (docs/identify.md).
FIT_MODES = 60
#: A direction of the scaled Jacobian with a singular value below this fraction of the
#: largest is not determined by the data (finite-difference noise is ~1e-7).
RANK_TOLERANCE = 1e-5
#: ... nor one whose standard error exceeds this (in log units: 0.5 = a factor 1.6).
MAX_LOG_ERROR = 0.5
#: Damping ratio the fit starts from when the start value is 0 (the log needs > 0).
DAMPING_START = 1e-3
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
#: Minimum record: this many periods of the first mode.
MIN_PERIODS = 10
#: Relative tolerance of the sample spacing (stamps within 1 % of the period).
RATE_TOLERANCE = 0.01
#: An input whose spectrum falls below this fraction of its peak has "no energy" there.
BAND_LEVEL = 1e-3
_SCALARS = ('length', 'body_position', 'linear_density', 'bending_stiffness', 'body_mass',
            'spring_stiffness')
_LISTS = ('sensor_positions', 'patch_starts', 'patch_ends')
_STRUCTURAL = ('beam.bending_stiffness', 'beam.linear_density', 'beam.body_mass',
               'beam.spring_stiffness', 'beam.body_position')
_SYMBOLS = {'beam.bending_stiffness': 'EI', 'beam.linear_density': 'rho',
            'beam.body_mass': 'm', 'beam.spring_stiffness': 'kappa',
            'beam.damping_ratio': 'zeta', 'beam.body_position': 'l0'}
UNITS = {'beam.bending_stiffness': 'N m^2', 'beam.linear_density': 'kg/m',
         'beam.body_mass': 'kg', 'beam.spring_stiffness': 'N/m', 'beam.damping_ratio': '',
         'beam.body_position': 'm', 'beam.sensor_positions': 'm', 'beam.patch_starts': 'm',
         'beam.patch_ends': 'm'}


class IdentifyError(ValueError):
    """Data (or a request) that identification cannot use: one line for the user."""


def _cut(text, limit=80):
    """`text` with control characters escaped, cut to `limit` characters."""
    text = str(text).encode('unicode_escape').decode('ascii')
    return text if len(text) <= limit else text[:limit - 3] + '...'


# -- the data ---------------------------------------------------------------------------
@dataclass
class Record:
    """
    Sampled inputs and outputs of the beam.

    Attributes
    ----------
    t : ndarray, shape (n,)
        Sample times (s); ``u[k]`` holds from ``t[k]`` to ``t[k + 1]`` and
        ``y[k]`` is the output at ``t[k]`` (as ``plant_node`` publishes them).
    u : ndarray, shape (n, k + 1)
        Inputs: body force (N), piezo moments (N m).
    y : ndarray, shape (n, r)
        Outputs in the config's ``output_model`` units.
    input_names, output_names : tuple of str
    source : str
        Where the data came from (for the parameter file's comments).

    """

    t: np.ndarray
    u: np.ndarray
    y: np.ndarray
    input_names: tuple = ()
    output_names: tuple = ()
    source: str = ''

    @property
    def dt(self):
        """Return the sample period (s): the median spacing."""
        return float(np.median(np.diff(self.t))) if self.t.size > 1 else float('nan')

    @property
    def duration(self):
        """Time from the first to the last sample (s)."""
        return float(self.t[-1] - self.t[0]) if self.t.size else 0.0


def read_csv(path):
    """
    Read a CSV of stamped inputs and outputs (a header row, then one row per sample).

    Columns: ``t`` (s), then ``u_<input>`` (``u_body_force``, ``u_piezo_1``,
    ...) and ``y_<output>`` (``y_body_displacement``, ``y_curvature_1``,
    ...) in any order; the names are those of `beam_observer.core.coefficients`
    and are matched against the config's.  Other columns are ignored.

    Raises
    ------
    IdentifyError
        Unreadable file, no ``t`` column, no input or no output column, a
        cell that is not a number (NaN is read as NaN: `check_record` reports it).

    """
    import csv
    try:
        with open(path, newline='', encoding='utf-8') as fh:
            rows = list(csv.reader(fh))
    except (OSError, UnicodeDecodeError) as err:
        raise IdentifyError(f'{_cut(path)}: cannot read the CSV '
                            f'({getattr(err, "strerror", None) or type(err).__name__})') from None
    if not rows:
        raise IdentifyError(f'{_cut(path)}: empty CSV (expected a header t, u_..., y_...)')
    header = [h.strip() for h in rows[0]]
    if 't' not in header:
        raise IdentifyError(f'{_cut(path)}: no column t (the header has '
                            f'{_cut(", ".join(header))})')
    ui = [i for i, h in enumerate(header) if h.startswith('u_')]
    yi = [i for i, h in enumerate(header) if h.startswith('y_')]
    if not ui:
        raise IdentifyError(f'{_cut(path)}: no inputs (no column u_<name>, e.g. u_body_force)')
    if not yi:
        raise IdentifyError(f'{_cut(path)}: no outputs (no column y_<name>, e.g. '
                            'y_body_displacement)')
    body = [r for r in rows[1:] if r]
    try:
        data = np.array([[float(c) for c in r] for r in body], dtype=float)
    except ValueError:
        bad = next(i for i, r in enumerate(body) if not _numbers(r))
        raise IdentifyError(f'{_cut(path)}: row {bad + 2} is not numbers: '
                            f'{_cut(",".join(body[bad]))}') from None
    if data.ndim != 2 or data.shape[0] == 0 or data.shape[1] != len(header):
        raise IdentifyError(f'{_cut(path)}: every row needs {len(header)} values, one per '
                            'header column')
    return Record(data[:, header.index('t')], data[:, ui], data[:, yi],
                  tuple(header[i][2:] for i in ui), tuple(header[i][2:] for i in yi),
                  str(path))


def _numbers(row):
    try:
        [float(c) for c in row]
    except ValueError:
        return False
    return True


def write_csv(path, record):
    """Write `record` as the CSV `read_csv` reads."""
    import csv
    with open(path, 'w', newline='', encoding='utf-8') as fh:
        w = csv.writer(fh)
        w.writerow(['t', *(f'u_{n}' for n in record.input_names),
                    *(f'y_{n}' for n in record.output_names)])
        for k in range(record.t.size):
            w.writerow([repr(float(record.t[k])), *map(repr, map(float, record.u[k])),
                        *map(repr, map(float, record.y[k]))])


# -- the assumed model ------------------------------------------------------------------
def _values(settings):
    return dict(settings if isinstance(settings, dict) else settings.values)


def base_beam(values):
    """`BeamParameters` of the ``beam.*`` entries of a flat dict of values."""
    kwargs = {k: values[f'beam.{k}'] for k in _SCALARS if f'beam.{k}' in values}
    kwargs.update({k: tuple(values[f'beam.{k}']) for k in _LISTS if f'beam.{k}' in values})
    return BeamParameters(**kwargs)


def _parse_key(key):
    """``beam.sensor_positions[2]`` -> (``sensor_positions``, 2); scalars -> (name, None)."""
    name, index = key, None
    if key.endswith(']') and '[' in key:
        name, _, rest = key[:-1].partition('[')
        if not rest.isdigit():
            raise IdentifyError(f'--free {_cut(key)}: expected KEY or KEY[INDEX]')
        index = int(rest)
    if not name.startswith('beam.'):
        raise IdentifyError(f'--free {_cut(key)}: only beam.* parameters can be identified')
    field_ = name[len('beam.'):]
    if field_ == 'damping_ratio' and index is None:
        return field_, None
    if field_ in _SCALARS[1:] and index is None:
        return field_, None
    if field_ in _LISTS:
        if index is None:
            raise IdentifyError(f'--free {_cut(key)}: name one element, e.g. {name}[0]')
        return field_, index
    raise IdentifyError(f'--free {_cut(key)}: not an identifiable parameter (one of '
                        f'{", ".join(DEFAULT_FREE)}, beam.body_position, '
                        'beam.sensor_positions[i], beam.patch_starts[i], beam.patch_ends[i])')


def start_values(values, free):
    """Start value of each free key (``beam.damping_ratio`` 0 if the config has none)."""
    beam = base_beam(values)
    out = []
    for key in free:
        name, index = _parse_key(key)
        if name == 'damping_ratio':
            out.append(float(values.get('beam.damping_ratio', 0.0)))
        elif index is None:
            out.append(float(getattr(beam, name)))
        else:
            seq = getattr(beam, name)
            if index >= len(seq):
                raise IdentifyError(f'--free {_cut(key)}: the config has {len(seq)} '
                                    f'{name.replace("_", " ")}')
            out.append(float(seq[index]))
    return np.array(out)


def model_of(values, free, theta):
    """Return the beam and the damping ratio of the free keys at `theta` (others: `values`)."""
    beam = base_beam(values)
    zeta = float(values.get('beam.damping_ratio', 0.0))
    scal, lists = {}, {k: list(getattr(beam, k)) for k in _LISTS}
    for key, v in zip(free, theta):
        name, index = _parse_key(key)
        if name == 'damping_ratio':
            zeta = float(v)
        elif index is None:
            scal[name] = float(v)
        else:
            lists[name][index] = float(v)
    return replace(beam, **scal, **{k: tuple(v) for k, v in lists.items()}), zeta


# -- the exact sampled-data model -------------------------------------------------------
def _mode_filters(omega, zeta, dt):
    """
    Per mode, the exact ZOH step ``x_{k+1} = Phi x_k + g v_k`` of ``(xi_j, eta_j)``.

    The map of `beam_observer.core.plant.DampedFlow` (the plant's damped flow,
    one implementation), read off it: ``Phi = [[m11, m12], [m21, m22]]`` and
    ``g`` its held-input response to ``v_k = (B1 u_k)_j = 1``.
    Returns ``m11, m12, m21, m22, g_xi, g_eta`` (arrays over the modes).
    """
    from beam_observer.core.plant import DampedFlow
    w = np.asarray(omega, float)
    flow = DampedFlow(w, np.ones((w.size, 1)), dt, zeta)
    return (flow.m11, flow.m12, flow.m21, flow.m22, flow.input_xi[:, 0],
            flow.input_eta[:, 0])


def forced_modes(system, zeta, dt, u):
    """
    ``xi_j(t_k)`` of every mode from a zero state with `u` held over each step.

    One second-order filter per mode (`scipy.signal.lfilter`): ``xi(z) / v(z) =
    (g_xi z + m12 g_eta - m22 g_xi) / (z^2 - (m11 + m22) z + det Phi)``.

    Returns
    -------
    ndarray, shape (n, M)

    """
    from scipy.signal import lfilter
    m11, m12, m21, m22, g_xi, g_eta = _mode_filters(system.omega, zeta, dt)
    v = system.b1 @ np.asarray(u, float).T                # (M, n): (B1 u_k)_j
    out = np.empty_like(v)
    for j in range(v.shape[0]):
        b = [0.0, g_xi[j], m12[j] * g_eta[j] - m22[j] * g_xi[j]]
        a = [1.0, -(m11[j] + m22[j]), m11[j] * m22[j] - m12[j] * m21[j]]
        out[j] = lfilter(b, a, v[j])
    return out.T


def free_poles(omega, zeta, step):
    """
    ``q_j = exp((-zeta omega_j + i omega_dj) step)``: mode j's free motion over `step` seconds.

    ``xi_j(t_0 + i step) = Re(a_j q_j^i)`` for a complex amplitude ``a_j``
    set by the initial state (``omega_dj = omega_j sqrt(1 - zeta^2)``).
    """
    w = np.asarray(omega, float)
    return np.exp((-zeta * w + 1j * w * math.sqrt(1.0 - zeta * zeta)) * step)


def free_basis(omega, zeta, dt, n):
    """
    ``exp(-zeta omega t_k) (cos, sin)(omega_d t_k)`` per mode: the span of the free motion.

    Returns two arrays of shape (n, M).
    """
    z = _powers(free_poles(omega, zeta, dt), n)
    return z.real, z.imag


def _powers(q, n, block=64):
    """
    ``q_j^i`` for ``i = 0 .. n - 1``: shape (n, M).

    ``q^(b m + i) = q^(b m) q^i`` with both factors from the logarithm (no
    error accumulated along the record, one complex product per entry).
    """
    lq = np.log(np.asarray(q, complex))[None, :]
    inner = np.exp(np.arange(block, dtype=float)[:, None] * lq)
    outer = np.exp(np.arange(0, n, block, dtype=float)[:, None] * lq)
    return (outer[:, None, :] * inner[None, :, :]).reshape(-1, lq.size)[:n]


def _geometric(mu, n):
    """``sum_{i < n} exp(mu i)`` elementwise (complex `mu`; ``n`` where ``mu == 0``)."""
    small = mu == 0
    den = np.expm1(np.where(small, 1.0, mu))
    return np.where(small, float(n), np.expm1(n * mu) / den)


def simulate_outputs(system, zeta, dt, u, initial_state=None):
    """``y_k = C1 xi(t_k)`` of the exact ZOH model (no noise), from `initial_state` or zero."""
    xi = forced_modes(system, zeta, dt, u)
    if initial_state is not None:
        n_modes = system.n_modes
        m11, m12, _, m22, _, _ = _mode_filters(system.omega, zeta, dt)
        z = np.asarray(initial_state, float)
        xi0, eta0 = z[:n_modes], z[n_modes:]
        c, s = free_basis(system.omega, zeta, dt, xi.shape[0])
        w = np.asarray(system.omega)
        wd = w * math.sqrt(1 - zeta * zeta)
        # Phi^k_11 = env (cos + zeta w sin / wd), Phi^k_12 = env w sin / wd
        xi += c * xi0 + s * ((zeta * w * xi0 + w * eta0) / wd)
    return xi @ system.c1.T


class _Projector:
    """
    Least-squares removal of the free response of the model modes (variable projection).

    The initial state of every model mode enters the outputs linearly,
    ``y_s(i) = sum_j W_sj (c_j Re q_j^i + d_j Im q_j^i)`` (`free_poles`), and
    is fitted at every trial.  The Gram matrix of that basis is formed in
    closed form (geometric sums of ``q_j q_l`` and ``q_j conj(q_l)``: O(M^2),
    not O(n M^2)); a direction of it below ``1e-10`` of the largest (two
    modes that alias onto one sampled frequency) is left out.
    """

    def __init__(self, c1, weights, poles, n):
        self.c1w = c1 * weights[:, None]                     # (r, M), weighted outputs
        ww = self.c1w.T @ self.c1w                           # (M, M)
        lq = np.log(poles)
        s_a = _geometric(lq[:, None] + lq[None, :], n)             # sum q_j^i q_l^i
        s_b = _geometric(lq[:, None] + np.conj(lq)[None, :], n)    # sum q_j^i conj(q_l)^i
        cc = 0.5 * (s_a + s_b).real
        ss = 0.5 * (s_b - s_a).real
        cs = 0.5 * (s_a - s_b).imag                                # sum Re q_j^i Im q_l^i
        gram = np.block([[cc * ww, cs * ww], [cs.T * ww, ss * ww]])
        scale = np.sqrt(np.maximum(np.diag(gram), 1e-300))
        self.scale = scale
        g = gram / scale[:, None] / scale[None, :]
        evals, evecs = np.linalg.eigh(g)
        keep = evals > 1e-10 * evals.max()
        self.inv = (evecs[:, keep] / evals[keep]) @ evecs[:, keep].T
        self.z = _powers(poles, n)                           # (n, M) complex

    def __call__(self, res):
        """Return `res` (n, r, weighted) less its projection on the free response."""
        proj = res @ self.c1w                                # (n, M)
        rhs = np.concatenate([np.einsum('km,km->m', self.z.real, proj),
                              np.einsum('km,km->m', self.z.imag, proj)]) / self.scale
        coef = (self.inv @ rhs) / self.scale
        m = self.z.shape[1]
        xi = self.z.real * coef[:m] + self.z.imag * coef[m:]
        return res - xi @ self.c1w.T, coef


# -- the fit ----------------------------------------------------------------------------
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


# -- data checks ------------------------------------------------------------------------
def input_band(record, level=BAND_LEVEL):
    """
    Return ``(f_low, f_high)`` in Hz: where the inputs' summed spectrum exceeds `level` x its peak.

    Welch periodogram of each input channel (normalised by its limit-free
    RMS), summed; the highest frequency with energy is what ``excitation``
    checks the modes against.
    """
    from scipy.signal import welch
    u = np.asarray(record.u, float)
    fs = 1.0 / record.dt
    nper = int(min(u.shape[0], max(256, 2 ** int(math.log2(max(fs * 4.0, 2.0))))))
    total = None
    for ch in range(u.shape[1]):
        if not np.any(u[:, ch]):
            continue
        f, pxx = welch(u[:, ch], fs=fs, nperseg=nper, detrend=False)
        total = pxx if total is None else total + pxx
    if total is None:
        return 0.0, 0.0
    above = np.flatnonzero(total >= level * total.max())
    return float(f[above[0]]), float(f[above[-1]])


def check_record(record, settings, free=DEFAULT_FREE, rate=None, input_limits=None):
    """
    Check data before a fit; raise `IdentifyError` with one line saying what it lacks.

    Parameters
    ----------
    record : Record
        The data: stamps, inputs and outputs.
    settings : Settings or dict
        The assumed model (the numbers of inputs and outputs, the start modes).
    free : sequence of str
        The parameter keys to fit.
    rate : float, optional
        The rate the data must have (Hz; the config's ``observer.rate``).
    input_limits : sequence of float, optional
        Actuator limits: an input held at one for 3 samples or more is clipped.

    Returns
    -------
    Record
        With the columns in the config's order.

    """
    values = _values(settings)
    beam = base_beam(values)
    in_names = ['body_force'] + [f'piezo_{i + 1}' for i in range(len(beam.patch_starts))]
    out_names = ['body_displacement'] + [f'curvature_{i + 1}'
                                         for i in range(len(beam.sensor_positions))]
    t, u, y = (np.asarray(a, float) for a in (record.t, record.u, record.y))
    if u.ndim != 2 or u.shape[1] == 0 or u.shape[0] == 0:
        raise IdentifyError('the data has no inputs')
    if y.ndim != 2 or y.shape[1] == 0 or y.shape[0] == 0:
        raise IdentifyError('the data has no outputs')
    u = _reorder(u, record.input_names, in_names, 'inputs', 'beam.patch_starts has '
                 f'{len(beam.patch_starts)} piezo patches')
    y = _reorder(y, record.output_names, out_names, 'outputs', 'beam.sensor_positions has '
                 f'{len(beam.sensor_positions)} curvature sensors')
    for arr, names, what in ((t[:, None], ['t'], 'stamp'), (u, in_names, 'input'),
                             (y, out_names, 'output')):
        bad = np.argwhere(~np.isfinite(arr))
        if bad.size:
            k, c = bad[0]
            val = arr[k, c]
            raise IdentifyError(f'{what} {names[c]} is {val} at sample {k}'
                                f'{"" if what == "stamp" else f" (t = {t[k]:.6g} s)"}: the '
                                'data must be finite')
    if t.size < 3:
        raise IdentifyError(f'{t.size} samples: too short')
    dts = np.diff(t)
    if np.any(dts <= 0):
        k = int(np.flatnonzero(dts <= 0)[0])
        raise IdentifyError(f'the stamps go back or repeat at sample {k + 1} (t = '
                            f'{t[k + 1]:.6g} s): the samples must be in time order')
    dt = float(np.median(dts))
    gap = np.flatnonzero(dts > (1 + RATE_TOLERANCE) * dt)
    if gap.size:
        k = int(gap[0])
        raise IdentifyError(f'a gap of {dts[k]:.6g} s after t = {t[k]:.6g} s '
                            f'({gap.size} gap{"s" * (gap.size > 1)} in all; the period is '
                            f'{dt:.6g} s): identification needs evenly spaced samples')
    uneven = np.flatnonzero(dts < (1 - RATE_TOLERANCE) * dt)
    if uneven.size:
        k = int(uneven[0])
        raise IdentifyError(f'samples {dts[k]:.6g} s apart after t = {t[k]:.6g} s (the '
                            f'period is {dt:.6g} s): identification needs evenly spaced '
                            'samples')
    if rate is not None and abs(1.0 / dt - rate) > RATE_TOLERANCE * rate:
        raise IdentifyError(f"the samples come at {1 / dt:.6g} Hz, the config's "
                            f'observer.rate is {rate:g} Hz (the observer runs at it)')
    system = build_system(beam, max(8, len(free) + 4), values.get('output_model', 'paper'))
    f1 = system.omega[0] / (2 * np.pi)
    need = MIN_PERIODS / f1
    duration = float(t[-1] - t[0])
    if duration < need:
        raise IdentifyError(f'{duration:.3g} s of data is too short: at least {need:.3g} s '
                            f'({MIN_PERIODS} periods of mode 1 at {f1:.3g} Hz; 30-60 s '
                            'recommended)')
    if not np.any(u):
        raise IdentifyError('every input is zero: nothing excites the beam (record with a '
                            'chirp on the body force, docs/identify.md)')
    for c, name in enumerate(out_names):
        if np.ptp(y[:, c]) == 0:
            raise IdentifyError(f'output {name} never changes ({y[0, c]:g}): a dead or '
                                'disconnected sensor sees nothing')
    _check_clipping(u, in_names, 'input', input_limits)
    _check_clipping(y, out_names, 'output', None)
    rec = Record(t, u, y, tuple(in_names), tuple(out_names), record.source)
    n_need = sum(1 for k in free if k in _STRUCTURAL)
    if n_need:
        lo, hi = input_band(rec)
        f = system.omega / (2 * np.pi)
        excited = np.flatnonzero((f >= lo * 0.9) & (f <= hi * 1.1))
        if excited.size < n_need:
            first_missing = int(np.flatnonzero(f > hi * 1.1)[0]) + 1 if np.any(
                f > hi * 1.1) else system.n_modes + 1
            names = ', '.join(_SYMBOLS.get(k, k) for k in free if k in _STRUCTURAL)
            raise IdentifyError(
                f'the input has no energy above {hi:.3g} Hz: modes {first_missing} and up '
                f'are not excited (mode {first_missing} at {f[first_missing - 1]:.3g} Hz; the '
                f'{n_need} free parameters {names} need {n_need} excited modes, '
                f'{excited.size} are: excite up to {1.2 * f[n_need - 1]:.3g} Hz)')
    return rec


def _reorder(arr, have, want, what, why):
    have = list(have)
    if arr.shape[1] != len(want):
        raise IdentifyError(f'the data has {arr.shape[1]} {what}, the config {len(want)} '
                            f'({why})')
    if not have:
        return arr
    missing = [n for n in want if n not in have]
    if missing:
        raise IdentifyError(f'the data\'s {what} are {_cut(", ".join(have))}; the config '
                            f'expects {", ".join(want)}')
    return arr[:, [have.index(n) for n in want]]


def _check_clipping(arr, names, what, limits):
    for c, name in enumerate(names):
        col = arr[:, c]
        if not np.any(col):
            continue
        if limits is not None and c < len(limits):
            at = np.abs(col) >= limits[c] * (1 - 1e-12)
            if _longest_run(at) >= 3:
                raise IdentifyError(f'{what} {name} is clipped at its limit {limits[c]:g} '
                                    f'({int(at.sum())} samples): the fit needs the '
                                    'unclipped signal (lower the amplitude)')
        if np.unique(col).size < 0.1 * col.size:
            continue                       # piecewise constant (steps): no saturation test
        for extreme in (col.max(), col.min()):
            at = col == extreme
            if _longest_run(at) >= 3:
                raise IdentifyError(f'{what} {name} is saturated at {extreme:g} '
                                    f'({int(at.sum())} samples held there): clipped samples '
                                    'cannot be fitted')


def _longest_run(mask):
    if not mask.any():
        return 0
    m = np.concatenate([[0], mask.astype(np.int8), [0]])
    d = np.diff(m)
    return int((np.flatnonzero(d == -1) - np.flatnonzero(d == 1)).max())


# -- recordings in memory (tests, the demo) ---------------------------------------------
TRUTH_OFFSETS = {'beam.bending_stiffness': 1.03, 'beam.linear_density': 0.98,
                 'beam.body_mass': 0.92, 'beam.spring_stiffness': 1.06}
TRUTH_DAMPING = 0.002


def true_beam(values, offsets=None):
    """Return the beam of `values` with the issue's offsets (EI +3, rho -2, m -8, kappa +6 %)."""
    offsets = TRUTH_OFFSETS if offsets is None else offsets
    beam = base_beam(_values(values))
    return replace(beam, **{k[len('beam.'):]: getattr(beam, k[len('beam.'):]) * f
                            for k, f in offsets.items()})


def record_plant(system, dt, t_end, signals, damping_ratio=0.0, noise_sigma=0.0, seed=0,
                 initial_state=None, source='simulated'):
    """
    Run a `beam_observer.core.plant.ModalPlant` (modal or finite-element system) and record it.

    The same loop as ``plant_node``: output at ``t_k``, then the step with
    ``u(t_k)`` held.  `noise_sigma` (per output, or one value) is
    `MeasurementNoise`.

    Returns
    -------
    Record

    """
    from beam_observer.core.plant import input_vector, MeasurementNoise, ModalPlant
    noise = None
    if np.any(np.asarray(noise_sigma) > 0):
        noise = MeasurementNoise(noise_sigma, system.n_outputs, seed)
    plant = ModalPlant(system, dt, initial_state, noise, damping_ratio)
    n = int(round(t_end / dt)) + 1
    t = np.arange(n) * dt
    u = np.empty((n, system.n_inputs))
    y = np.empty((n, system.n_outputs))
    for k in range(n):
        u[k] = input_vector(signals, system.n_inputs, t[k])
        y[k] = plant.output()
        plant.step(u[k])
    return Record(t, u, y, tuple(system.input_names), tuple(system.output_names), source)


def chirp(amplitude=1.0, f_start=1.0, f_end=120.0, sweep=10.0, channel=0):
    """Return the identification input: a linear chirp on the body force, every `sweep` s."""
    from beam_observer.core.plant import InputSignal
    return [InputSignal('chirp', channel, amplitude, f_start, f_end, sweep)]


# -- what identify writes -----------------------------------------------------------------
def parameter_file_text(result, record, config=''):
    """
    Return the ROS 2 parameter file of the identified keys only (``/**: ros__parameters:``).

    Comments: where the data came from, how much was fitted, the residual,
    each value's standard error, and what was not identified.  Taken on top of
    the usual config (``--params-file`` of the CLI and of ``ros2 run``).
    """
    values = result.values()
    lines = ['# beam_observer: beam parameters identified by `beam-observer identify` '
             '(docs/identify.md).',
             '# Use on top of the usual config: beam-observer CMD --config config/beam.yaml '
             '--params-file THIS,',
             '# ros2 run beam_observer NODE --ros-args --params-file config/beam.yaml '
             '--params-file THIS.',
             f'# data: {_cut(record.source, 120)}: {record.t.size} samples at '
             f'{1 / result.dt:.6g} Hz ({record.duration:.6g} s), inputs '
             f'{", ".join(record.input_names)}, outputs {", ".join(record.output_names)}',
             f'# fitted: {result.n_samples} samples (every {result.every}), '
             f'{result.modes} model modes, {result.nfev} evaluations, {result.seconds:.1f} s',
             f'# residual RMS {result.residual_rms:.3e} of the outputs (weighted by their '
             f'RMS; {result.residual_rms_start:.3e} at the start values)']
    if config:
        lines.append(f'# start values: {_cut(config, 120)}')
    for n, s, v, e, ok in zip(result.names, result.start, result.value, result.stderr,
                              result.identified):
        if ok:
            lines.append(f'# {n}: {s:.10g} -> {v:.10g} +- {e:.2g} (one standard error)')
    for w in result.unidentified + result.warnings:
        lines.append(f'# warning: {_cut(w, 200)}')
    lines += ['/**:', '  ros__parameters:']
    groups = {}
    for key, v in values.items():
        head, _, rest = key.partition('.')
        groups.setdefault(head, []).append((rest, v))
    for head, items in groups.items():
        lines.append(f'    {head}:')
        for rest, v in items:
            i = result.names.index(f'{head}.{rest}')
            unit = UNITS.get(f'{head}.{rest}', '')
            lines.append(f'      {rest}: {v!r}   # +- {result.stderr[i]:.2g}'
                         + (f' {unit}' if unit else ''))
    if not values:
        lines.append('    {}')
    return '\n'.join(lines) + '\n'


def write_parameter_file(path, result, record, config=''):
    """Write `parameter_file_text` to `path` (a new file: nothing is overwritten)."""
    with open(path, 'x', encoding='utf-8') as fh:
        fh.write(parameter_file_text(result, record, config))


def plot_report(path, result, record, window=0.5):
    """
    Write the report PNG: measured and modelled outputs, the residual, the parameters.

    Top: each output over the last `window` seconds fitted, measured and the
    model at the start and identified values; middle: the weighted residual
    of each output over the whole record; bottom: each parameter's change
    from its start with its standard error (1 sigma).
    """
    from beam_observer.studies.figures import pyplot
    plt = pyplot()
    prob = result.problem
    t = record.t[prob.used] - record.t[0]
    before = prob.outputs(np.zeros_like(result.x))
    after = prob.outputs(result.x)
    measured = prob.y / prob.weights
    r = measured.shape[1]
    fig = plt.figure(figsize=(11, 8.5))
    grid = fig.add_gridspec(3, r)
    last = t >= t[-1] - window
    for s in range(r):
        ax = fig.add_subplot(grid[0, s])
        ax.plot(t[last], measured[last, s], 'k', lw=1.6, label='measured')
        ax.plot(t[last], before[last, s], 'C3', lw=0.8, label='start values')
        ax.plot(t[last], after[last, s], 'C0--', lw=0.9, label='identified')
        ax.set_title(record.output_names[s], fontsize=9)
        ax.tick_params(labelsize=7)
        ax.set_xlabel('t (s)', fontsize=8)
        if s == 0:
            ax.legend(fontsize=7)
    ax = fig.add_subplot(grid[1, :])
    res = (measured - after) * prob.weights
    for s in range(r):
        ax.plot(t, res[:, s], lw=0.5, label=record.output_names[s])
    ax.set_xlabel('t (s)')
    ax.set_ylabel('residual / output RMS')
    ax.set_title(f'residual after the fit: RMS {result.residual_rms:.2e} '
                 f'(start {result.residual_rms_start:.2e})', fontsize=9)
    ax.legend(fontsize=7, ncol=r)
    ax = fig.add_subplot(grid[2, :])
    ok = result.identified
    change = np.where(result.start != 0, result.value / np.where(result.start != 0,
                                                                 result.start, 1) - 1, 0)
    safe = np.where(result.start != 0, result.start, 1)
    err = np.where(result.start != 0, result.stderr / safe, 0)
    pos = np.arange(len(result.names))
    labels = [n.replace('beam.', '') for n in result.names]
    rel = [i for i in pos if ok[i] and result.start[i] != 0]
    ax.errorbar(pos[rel], 100 * change[rel], yerr=100 * np.nan_to_num(err[rel]), fmt='o',
                capsize=4)
    for i in pos:
        if not ok[i]:
            ax.annotate('not identified', (i, 0), ha='center', fontsize=8, color='C3')
        elif result.start[i] == 0:
            ax.annotate(f'{result.value[i]:.3g} +- {result.stderr[i]:.1g}', (i, 0),
                        ha='center', fontsize=8)
    ax.axhline(0, color='0.6', lw=0.8)
    ax.set_xticks(pos)
    ax.set_xticklabels(labels, fontsize=8)
    ax.set_ylabel('change from start (%), +- 1 s.e.')
    fig.suptitle(f'identify: {_cut(record.source, 80)}', fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
