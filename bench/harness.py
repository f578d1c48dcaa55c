"""
Common harness of the benchmarks in ``bench/``: timing, machine, markdown.

Every benchmark module exposes ``NAME``, ``TITLE`` and ``run(quick=False)``
returning a `Section`; ``bench/run.py`` runs them, prints the markdown and
writes ``bench/RESULTS.md``.  The machines here are shared and noisy, so a
benchmark never reports a bare time as a verdict: it times its own code and
its baseline in the same run, alternating between them (`interleave`), and
reports medians and their ratio.

Import this module (or ``beam_observer``) before numpy: ``beam_observer``
limits OpenBLAS to one thread unless the user chose otherwise.
"""

import ctypes
from dataclasses import dataclass, field
import datetime
import math
import os
import platform
import subprocess
import sys
import time

import beam_observer.blas  # noqa: F401  (first: one BLAS thread)
import numpy as np
import scipy

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


# -- timing -----------------------------------------------------------------
class Skip(Exception):
    """Raised by a timed case that gives up (e.g. one call over its time limit)."""


class Deadline:
    """
    A wall-clock limit for one call; `check` raises `Skip` once it has passed.

    Parameters
    ----------
    seconds : float
        Time allowed from each `start`.

    """

    def __init__(self, seconds):
        self.seconds = seconds
        self.end = math.inf

    def start(self):
        """Start the clock for one call."""
        self.end = time.perf_counter() + self.seconds

    def check(self):
        """Raise `Skip` if the current call has run out of time."""
        if time.perf_counter() > self.end:
            raise Skip(f'skipped: one call > {self.seconds:g} s')


@dataclass
class Timing:
    """
    Repeated measurements of one case, in seconds per call.

    Attributes
    ----------
    samples : list of float
        One entry per repeat: the mean time of one call within that repeat.
    calls : int
        Calls per repeat.
    skipped : str
        Why the case was not (fully) measured, or ``''``.

    """

    samples: list = field(default_factory=list)
    calls: int = 0
    skipped: str = ''

    @property
    def median(self):
        """Median over repeats (s per call), NaN without samples."""
        return float(np.median(self.samples)) if self.samples else math.nan

    @property
    def best(self):
        """Fastest repeat (s per call), NaN without samples."""
        return float(min(self.samples)) if self.samples else math.nan


def time_calls(func, calls):
    """
    Return the mean wall time of one call of ``func()`` over `calls` calls.

    Parameters
    ----------
    func : callable
        Called without arguments.
    calls : int
        Number of calls, in one timed loop.

    """
    clock = time.perf_counter
    start = clock()
    for _ in range(calls):
        func()
    return (clock() - start) / calls


def calibrate(func, target):
    """
    Return how many calls of `func` take about `target` seconds (at least 1).

    Parameters
    ----------
    func : callable
        Called without arguments.
    target : float
        Wanted duration of one timed loop (s).

    """
    calls = 1
    while True:
        t = time_calls(func, calls) * calls
        if t >= 0.2 * target or calls >= 1 << 24:
            return max(1, int(calls * target / max(t, 1e-9)))
        calls *= 10


def interleave(cases, repeats, target=0.02, budget=math.inf):
    """
    Time several cases in alternation, so that machine noise hits them alike.

    Each repeat runs every case once (in an order rotated by one each
    repeat), as a loop of a calibrated number of calls lasting about
    `target` seconds.  A case whose measurements have used up `budget`
    seconds stops early, keeping the samples it has (at least one).  A case
    that raises `Skip` is dropped, with the reason in ``Timing.skipped`` (and
    no samples if it never completed a timed loop).

    Parameters
    ----------
    cases : dict of str to callable
        Name to a function called without arguments (it may carry state).
    repeats : int
        Number of rounds.
    target : float
        Duration of one timed loop (s).
    budget : float or dict of str to float
        Total measuring time allowed per case (s).

    Returns
    -------
    dict of str to Timing

    """
    names = list(cases)
    budgets = budget if isinstance(budget, dict) else dict.fromkeys(names, budget)
    out = {name: Timing() for name in names}
    spent = dict.fromkeys(names, 0.0)
    dropped = set()
    for name in names:
        start = time.perf_counter()
        try:
            out[name].calls = calibrate(cases[name], target)
        except Skip as skip:
            out[name].skipped = str(skip)
            dropped.add(name)
        spent[name] += time.perf_counter() - start
    for rep in range(repeats):
        for name in names[rep % len(names):] + names[:rep % len(names)]:
            timing = out[name]
            if name in dropped:
                continue
            if timing.samples and spent[name] >= budgets.get(name, math.inf):
                timing.skipped = timing.skipped or (
                    f'{len(timing.samples)} of {repeats} repeats (budget '
                    f'{budgets[name]:g} s)')
                continue
            start = time.perf_counter()
            try:
                timing.samples.append(time_calls(cases[name], timing.calls))
            except Skip as skip:
                timing.skipped = str(skip)
                dropped.add(name)
            spent[name] += time.perf_counter() - start
    return out


def timed(func):
    """
    Call ``func()`` once and return ``(result, seconds)``.

    Parameters
    ----------
    func : callable
        Called without arguments.

    """
    start = time.perf_counter()
    result = func()
    return result, time.perf_counter() - start


# -- formatting ---------------------------------------------------------------
def fmt_time(seconds):
    """Format a duration with a unit (ns, us, ms, s)."""
    if seconds is None or not math.isfinite(seconds):
        return 'n/a'
    for unit, scale in (('s', 1.0), ('ms', 1e-3), ('us', 1e-6)):
        if seconds >= scale:
            return f'{seconds / scale:.3g} {unit}'
    return f'{seconds / 1e-9:.3g} ns'


def fmt_ratio(ratio):
    """Format a ratio as ``123x`` (three significant digits)."""
    if ratio is None or not math.isfinite(ratio):
        return 'n/a'
    return f'{ratio:.3g}x' if ratio < 1e4 else f'{ratio:.2e}x'


def fmt_sci(value):
    """Format a small number such as a relative error, ``1.2e-09``."""
    if value is None or not math.isfinite(value):
        return 'n/a'
    return f'{value:.1e}'


@dataclass
class Cell:
    """
    One table cell: its text and, when it shows a number, that number.

    Attributes
    ----------
    text : str
        What the table shows.
    value : float or None
        The number behind `text` (for the smoke test and for reuse).

    """

    text: str
    value: float = None

    @classmethod
    def time(cls, seconds, suffix=''):
        """Return a cell showing a duration."""
        return cls(fmt_time(seconds) + suffix, seconds)

    @classmethod
    def ratio(cls, ratio, suffix=''):
        """Return a cell showing a ratio ``123x``."""
        return cls(fmt_ratio(ratio) + suffix, ratio)

    @classmethod
    def sci(cls, value, suffix=''):
        """Return a cell showing a small number in scientific notation."""
        return cls(fmt_sci(value) + suffix, value)


@dataclass
class Table:
    """
    A markdown table.

    Attributes
    ----------
    columns : list of str
        Header.
    rows : list of list
        Cells (`Cell` or str).
    caption : str
        Markdown printed above the table.

    """

    columns: list
    rows: list = field(default_factory=list)
    caption: str = ''

    def add(self, *cells):
        """Append one row; strings and numbers become cells."""
        if len(cells) != len(self.columns):
            raise ValueError(f'{len(cells)} cells for {len(self.columns)} columns')
        self.rows.append([c if isinstance(c, Cell) else Cell(str(c)) for c in cells])

    def markdown(self):
        """Return the table as markdown text."""
        def line(cells):
            return '| ' + ' | '.join(str(c).replace('|', '\\|') for c in cells) + ' |'
        lines = [self.caption, ''] if self.caption else []
        lines += [line(self.columns), line(['---'] * len(self.columns))]
        lines += [line(c.text for c in row) for row in self.rows]
        return '\n'.join(lines)


@dataclass
class Goal:
    """
    One goal of the issue and whether this run met it.

    Attributes
    ----------
    text : str
        The goal as stated.
    met : bool or None
        ``None`` when this run could not decide (e.g. quick mode).
    detail : str
        The numbers behind the verdict.

    """

    text: str
    met: bool
    detail: str = ''

    def markdown(self):
        """Return one markdown list item."""
        verdict = {True: '**met**', False: '**missed**', None: '**not decided**'}[self.met]
        return f'- {verdict}: {self.text}. {self.detail}'.rstrip()


@dataclass
class Section:
    """
    The result of one benchmark: tables, goals and notes.

    Attributes
    ----------
    name : str
        Short key (``observer_step``).
    title : str
        Heading in RESULTS.md.
    tables : list of Table
    goals : list of Goal
    notes : list of str
        Markdown paragraphs: method, baseline settings, explanations.
    seconds : float
        Wall time the benchmark took.

    """

    name: str
    title: str
    tables: list = field(default_factory=list)
    goals: list = field(default_factory=list)
    notes: list = field(default_factory=list)
    seconds: float = math.nan

    def markdown(self):
        """Return the section as markdown text."""
        parts = [f'## {self.title}']
        parts += [t.markdown() for t in self.tables]
        if self.goals:
            parts.append('Goals:\n\n' + '\n'.join(g.markdown() for g in self.goals))
        parts += self.notes
        parts.append(f'(This benchmark took {fmt_time(self.seconds)}.)')
        return '\n\n'.join(parts)


# -- machine ----------------------------------------------------------------
CLK_TCK = os.sysconf('SC_CLK_TCK')


def cpu_seconds(pid):
    """Return user + system CPU time of process `pid` (s), from ``/proc/PID/stat``."""
    try:
        with open(f'/proc/{pid}/stat') as fh:
            fields = fh.read().rsplit(')', 1)[1].split()
    except OSError:
        return float('nan')
    return (int(fields[11]) + int(fields[12])) / CLK_TCK


def machine_busy():
    """Return the CPU seconds all processes on the machine have used (``/proc/stat``)."""
    try:
        with open('/proc/stat') as fh:
            fields = [int(v) for v in fh.readline().split()[1:]]
    except (OSError, ValueError):
        return float('nan')
    idle = fields[3] + (fields[4] if len(fields) > 4 else 0)
    return (sum(fields[:8]) - idle) / CLK_TCK


def _cpu_model():
    try:
        with open('/proc/cpuinfo') as fh:
            for line in fh:
                if line.startswith('model name'):
                    return line.split(':', 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _openblas_runtime():
    """Threads and kernel of the OpenBLAS that numpy loaded, if it can be asked."""
    try:
        with open('/proc/self/maps') as fh:
            libs = sorted({ln.split()[-1] for ln in fh if 'openblas' in ln.lower()
                           and ln.split()[-1].startswith('/')})
    except OSError:
        return ''
    for path in libs:
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for prefix, suffix in (('scipy_openblas', '64_'), ('openblas', '64_'),
                               ('scipy_openblas', ''), ('openblas', '')):
            threads = getattr(lib, f'{prefix}_get_num_threads{suffix}', None)
            core = getattr(lib, f'{prefix}_get_corename{suffix}', None)
            if threads is not None:
                text = f'{threads()} thread(s)'
                if core is not None:
                    core.restype = ctypes.c_char_p
                    text += f', kernel {core().decode()}'
                return text
    return ''


def _blas():
    try:
        blas = np.show_config(mode='dicts')['Build Dependencies']['blas']
        text = f"{blas.get('name', '?')} {blas.get('version', '')}".strip()
        config = blas.get('openblas configuration', '')
    except Exception:   # older numpy: no dict mode
        return 'unknown'
    runtime = _openblas_runtime()
    extra = ', '.join(s for s in (runtime, config) if s)
    return f'{text} ({extra})' if extra else text


def _git_commit():
    try:
        head = subprocess.run(['git', 'rev-parse', '--short', 'HEAD'], cwd=REPO,
                              capture_output=True, text=True, timeout=10).stdout.strip()
        dirty = subprocess.run(['git', 'status', '--porcelain', '--untracked-files=no'],
                               cwd=REPO, capture_output=True, text=True,
                               timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return 'unknown'
    return f'{head} (with uncommitted changes)' if dirty else head


def machine_description():
    """
    Describe the machine, the software and its threading.

    Returns
    -------
    list of (str, str)
        ``(what, value)`` pairs: CPU, cores, load, Python, numpy, scipy,
        BLAS, BLAS threads setting, commit, date.

    """
    try:
        affinity = len(os.sched_getaffinity(0))
    except AttributeError:
        affinity = os.cpu_count()
    try:
        load = ', '.join(f'{v:.2f}' for v in os.getloadavg())
    except OSError:
        load = 'unknown'
    threads = ', '.join(f'{v}={os.environ[v]}' for v in
                        ('OPENBLAS_NUM_THREADS', 'OMP_NUM_THREADS', 'MKL_NUM_THREADS')
                        if v in os.environ) or 'not set'
    return [
        ('CPU', f'{_cpu_model()} ({platform.machine()})'),
        ('cores', f'{os.cpu_count()} logical, {affinity} usable by this process'),
        ('load average (1, 5, 15 min) at start', load),
        ('OS', platform.platform()),
        ('Python', sys.version.split()[0]),
        ('numpy / scipy', f'{np.__version__} / {scipy.__version__}'),
        ("numpy's BLAS", _blas()),
        ('BLAS thread variables', threads),
        ('commit', _git_commit()),
        ('date (UTC)', datetime.datetime.now(datetime.timezone.utc).strftime('%Y-%m-%d %H:%M')),
    ]


def machine_table(machine):
    """
    Return the machine description as a two-column `Table`.

    Parameters
    ----------
    machine : list of (str, str)
        From `machine_description`.

    """
    table = Table(['', ''])
    for what, value in machine:
        table.add(what, value)
    return table


def document(sections, machine, preamble=''):
    """
    Return the whole RESULTS.md text.

    Parameters
    ----------
    sections : list of Section
        The benchmark results, in order.
    machine : list of (str, str)
        From `machine_description`.
    preamble : str
        Markdown placed between the title and the machine table.

    """
    parts = ['# beam_observer benchmarks']
    if preamble:
        parts.append(preamble)
    parts += ['## Machine', machine_table(machine).markdown()]
    parts += [s.markdown() for s in sections]
    return '\n\n'.join(parts) + '\n'
