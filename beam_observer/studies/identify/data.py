"""
The data of identification: `Record`, the CSV format, `IdentifyError`.

`Record` holds stamps, inputs and outputs; `IdentifyError` is one line for
the user.
"""

from dataclasses import dataclass

import numpy as np


class IdentifyError(ValueError):
    """Data (or a request) that identification cannot use: one line for the user."""


def _cut(text, limit=80):
    """`text` with control characters escaped, cut to `limit` characters."""
    text = str(text).encode('unicode_escape').decode('ascii')
    return text if len(text) <= limit else text[:limit - 3] + '...'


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
