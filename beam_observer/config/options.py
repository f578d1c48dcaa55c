"""
Hostile input to the CLI and its parameter files, refused before any work (issue 19.7).

Every check raises `ParameterError` naming the option or the file, which the
CLI prints as one line and exits 2 with.  `check_cli` runs on the parsed
arguments before the command starts; `read_parameter_text` reads a
parameter file for `beam_observer.config.settings.load_parameter_file`.

Limits (stated, so that the refusals are predictable):

- `MAX_CONFIG_BYTES`: a parameter file above 1 MiB is refused unread
  (``config/beam.yaml`` is about 3 kB);
- `MAX_CONFIG_DEPTH`: nesting deeper than 32 levels is refused after a
  linear scan of the YAML tokens, before the recursive parse;
- `MAX_NUMBER_DIGITS`: a number written with more than 64 digits is refused;
- a float option that is not finite is refused (every command);
- ``simulate``: ``--dt`` at most ``--t-end``, and the samples the run keeps,
  ``(round(t_end / dt) + 1) x (2 max(N, NP) + 2) x 8 bytes`` per gain, at
  most `memory_budget` (half of the memory available now, at most
  `MAX_RUN_BYTES` = 2 GiB);
- output files (``--plot``, ``--csv``, ``--output``, ...): not empty, not a
  directory, in an existing directory where a file can be created (probed
  by creating and removing it), plots with an extension matplotlib writes
  (`PLOT_EXTENSIONS`).
"""

import math
import os
import re

from beam_observer.core.errors import ParameterError

#: Largest parameter file read (bytes).
MAX_CONFIG_BYTES = 1 << 20
#: Deepest nesting of mappings and sequences in a parameter file.
MAX_CONFIG_DEPTH = 32
#: Most digits in one number of a parameter file.
MAX_NUMBER_DIGITS = 64
#: Largest memory a simulate run may keep for its samples (bytes), whatever is free.
MAX_RUN_BYTES = 2 << 30
#: Extensions of ``--plot`` (and the other figure options) matplotlib's Agg backend writes.
PLOT_EXTENSIONS = ('.png', '.pdf', '.svg', '.jpg', '.jpeg', '.eps', '.ps')
#: Output-file options per argparse destination: figure (True) or data file (False).
OUTPUT_OPTIONS = {'plot': True, 'long_plot': True, 'fit_plot': True, 'csv': False,
                  'output': False}

_DIGITS = re.compile(r'[0-9]')


def _cut(text, limit=160):
    # (ParameterError echoes it with repr: control characters come out escaped)
    text = str(text)
    return text if len(text) <= limit else text[:limit - 3] + '...'


def _flag(dest):
    return '--' + dest.replace('_', '-')


# -- parameter files ------------------------------------------------------------------
def read_parameter_text(path, option='--config'):
    """
    Read a parameter file's text, refusing what would hang or exhaust the parser.

    Parameters
    ----------
    path : str
        The file.
    option : str
        What the refusal names beside the file.

    Returns
    -------
    str
        The text, checked: at most `MAX_CONFIG_BYTES`, UTF-8, nesting at
        most `MAX_CONFIG_DEPTH`, numbers of at most `MAX_NUMBER_DIGITS`
        digits (a YAML syntax error is left to the parser).

    Raises
    ------
    ParameterError
        Naming `option` and the file.

    """
    import yaml
    shown = _cut(path)
    if os.path.exists(path) and not os.path.isfile(path):
        # (before opening it: a FIFO would block, /dev/zero would never end)
        raise ParameterError(option, shown, 'a regular file')
    try:
        with open(path, 'rb') as fh:
            data = fh.read(MAX_CONFIG_BYTES + 1)
    except OSError as err:
        raise ParameterError(option, shown, f'a readable file ({err.strerror})') from None
    if len(data) > MAX_CONFIG_BYTES:
        raise ParameterError(option, shown, f'a parameter file of at most {MAX_CONFIG_BYTES} '
                             'bytes (1 MiB)')
    try:
        text = data.decode('utf-8')
    except UnicodeDecodeError as err:
        raise ParameterError(option, shown, f'UTF-8 text (byte {err.start} is not)') from None
    depth = 0
    try:
        for token in yaml.scan(text, Loader=yaml.SafeLoader):
            kind = type(token).__name__
            if kind in ('BlockMappingStartToken', 'BlockSequenceStartToken',
                        'FlowMappingStartToken', 'FlowSequenceStartToken'):
                depth += 1
                if depth > MAX_CONFIG_DEPTH:
                    line = token.start_mark.line + 1
                    raise ParameterError(option, shown, f'nesting of at most {MAX_CONFIG_DEPTH} '
                                         f'levels (deeper at line {line})')
            elif kind in ('BlockEndToken', 'FlowMappingEndToken', 'FlowSequenceEndToken'):
                depth -= 1
            elif kind == 'ScalarToken' and token.plain and len(token.value) > MAX_NUMBER_DIGITS \
                    and len(_DIGITS.findall(token.value)) > MAX_NUMBER_DIGITS:
                line = token.start_mark.line + 1
                raise ParameterError(option, shown, f'numbers of at most {MAX_NUMBER_DIGITS} '
                                     f'digits (line {line})')
    except yaml.YAMLError:
        pass        # the parser says where (load_parameter_file)
    return text


# -- CLI options ----------------------------------------------------------------------
def check_finite(args):
    """Refuse any float option (or list of floats) that is not a finite number."""
    for dest, value in sorted(vars(args).items()):
        values = value if isinstance(value, (list, tuple)) else [value]
        for v in values:
            if isinstance(v, float) and not math.isfinite(v):
                raise ParameterError(_flag(dest), value, 'finite numbers')


def memory_budget():
    """Return the bytes a run may keep: half of the memory available now, at most 2 GiB."""
    try:
        with open('/proc/meminfo') as fh:
            for line in fh:
                if line.startswith('MemAvailable:'):
                    return min(MAX_RUN_BYTES, int(line.split()[1]) * 1024 // 2)
    except (OSError, ValueError, IndexError):
        pass
    return MAX_RUN_BYTES


def check_run_length(t_end, dt, n_states, n_runs=1, budget=None):
    """
    Refuse a run whose ``--t-end`` and ``--dt`` give no sample or too many to keep.

    Parameters
    ----------
    t_end, dt : float
        ``--t-end`` and ``--dt`` (s), finite.
    n_states : int
        Values kept per sample (``2 max(N, NP)``; the time and the norm are added).
    n_runs : int
        Runs kept at once (one per gain).
    budget : int, optional
        Bytes (default `memory_budget`).

    Raises
    ------
    ParameterError
        Naming ``--dt`` or ``--t-end``.

    """
    if not dt > 0:
        raise ParameterError('--dt', dt, 'a step > 0 s')
    if not t_end > 0:
        raise ParameterError('--t-end', t_end, 'a run length > 0 s')
    if dt > t_end:
        raise ParameterError('--dt', dt, f'a step at most --t-end = {t_end:g} s (one sample at '
                             'least)')
    samples = t_end / dt + 1                      # (float: 1e24 is fine here)
    need = samples * 8.0 * (max(1, int(n_states)) + 2) * max(1, int(n_runs))
    budget = memory_budget() if budget is None else budget
    if need > budget:
        raise ParameterError(
            '--t-end/--dt', [t_end, dt],
            f'a run that fits in memory: {samples:.3g} samples x {max(1, int(n_states)) + 2} '
            f'values x {max(1, int(n_runs))} runs x 8 bytes = {need / 2**30:.3g} GiB > '
            f'{budget / 2**30:.3g} GiB (half of the memory available, at most 2 GiB)')
    return int(round(t_end / dt))


def check_output_file(option, path, figure=False):
    """
    Refuse an output file that cannot be written, before the work that would fill it.

    Empty, a directory, in a directory that does not exist or where no file
    can be created (probed by creating and removing it), or a figure whose
    extension is not in `PLOT_EXTENSIONS`.

    Raises
    ------
    ParameterError
        Naming `option`.

    """
    shown = _cut(path)
    if not str(path).strip():
        raise ParameterError(option, repr(path), 'a file name (not empty)')
    if os.path.isdir(path):
        raise ParameterError(option, shown, 'a file, not a directory')
    if figure:
        ext = os.path.splitext(path)[1].lower()
        if ext not in PLOT_EXTENSIONS:
            raise ParameterError(option, shown, 'a figure file ending in '
                                 + ', '.join(PLOT_EXTENSIONS))
    parent = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(parent):
        raise ParameterError(option, shown, 'a file in an existing directory '
                             f'({_cut(parent, 120)!r} is not one)')
    if os.path.exists(path):
        if not os.path.isfile(path) or not os.access(path, os.W_OK):
            raise ParameterError(option, shown, 'a regular file that may be overwritten')
        return
    try:
        with open(path, 'x'):
            pass
        os.remove(path)
    except OSError as err:
        raise ParameterError(option, shown, f'a file that can be created ({err.strerror})'
                             ) from None


def check_cli(args):
    """
    Check the parsed arguments of any command before it starts (`beam_observer.cli.main`).

    Non-finite floats; the output files of `OUTPUT_OPTIONS` that were given;
    ``simulate``'s run length against the memory it would keep.

    Raises
    ------
    ParameterError
        Naming the option.

    """
    check_finite(args)
    # (decay's --csv, --plot and --fit-plot have defaults and are written with --atlas only)
    outputs = {} if getattr(args, 'atlas', None) is False else OUTPUT_OPTIONS
    for dest, figure in outputs.items():
        path = getattr(args, dest, None)
        if path is not None:
            check_output_file(_flag(dest), path, figure=figure)
    if getattr(args, 'command', None) == 'simulate':
        n = max(getattr(args, 'modes', None) or 1, getattr(args, 'plant_modes', None) or 0)
        check_run_length(args.t_end, args.dt, 2 * n, len(args.gains or [1]))
