"""
Data checks before a fit: bad data becomes one line that says what it lacks.

`check_record` raises `IdentifyError`; `input_band` is the inputs' band,
checked against the model's modal frequencies.
"""

import math

from beam_observer.core.modal import build_system
from beam_observer.studies.identify.data import _cut, IdentifyError, Record
from beam_observer.studies.identify.model import (_STRUCTURAL, _SYMBOLS, _values, base_beam,
                                                  DEFAULT_FREE)
import numpy as np


#: Minimum record: this many periods of the first mode.
MIN_PERIODS = 10
#: Relative tolerance of the sample spacing (stamps within 1 % of the period).
RATE_TOLERANCE = 0.01
#: An input whose spectrum falls below this fraction of its peak has "no energy" there.
BAND_LEVEL = 1e-3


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
