"""
What every command shares: the parameter files, the settings, progress lines, ``--dt``.

``--config`` (default ``config/beam.yaml``) and each ``--params-file`` on top
are read as the nodes read them (`beam_observer.config.settings`).
"""

import os
import sys
import time

from beam_observer.config.settings import load_parameter_file, Settings

#: config/beam.yaml of a source checkout (beam_observer/cli/ is two folders down).
DEFAULT_CONFIG = os.path.join(
    os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))),
    'config', 'beam.yaml')


def default_config():
    """``config/beam.yaml`` of a source checkout, else of the installed share dir."""
    if os.path.exists(DEFAULT_CONFIG):
        return DEFAULT_CONFIG
    share = os.path.join(sys.prefix, 'share', 'beam_observer', 'config', 'beam.yaml')
    return share if os.path.exists(share) else None


def config_values(args):
    """Return the values of ``--config`` (else config/beam.yaml), each ``--params-file`` on top."""
    path = args.config or default_config()
    values = load_parameter_file(path) if path else {}
    for extra in getattr(args, 'params_file', None) or ():
        values.update(load_parameter_file(extra))
    return values


def settings(args, **overrides):
    """Return the `Settings` of the files of `args` with the `overrides` that are not None."""
    values = config_values(args)
    for name, value in overrides.items():
        if value is not None:
            values[name] = value
    return Settings(values)


class Progress:
    """Progress lines on stderr for long runs (``label: 45%  3.2 s``)."""

    def __init__(self, label, quiet=False):
        self.label, self.quiet, self.start, self.last = label, quiet, time.monotonic(), -1

    def __call__(self, fraction):
        pct = int(100 * fraction)
        if self.quiet or pct // 10 == self.last // 10 and pct != 100:
            return
        self.last = pct
        print(f'{self.label}: {pct:3d}%  {time.monotonic() - self.start:6.1f} s',
              file=sys.stderr, flush=True)


class DtArg(float):
    """A float that remembers it was given on the command line (``--dt``)."""


def add_common(p):
    """Add ``--config``, ``--params-file`` and ``--quiet`` to the parser `p` of a command."""
    p.add_argument('--config', help='ROS 2 parameter file (default: config/beam.yaml)')
    p.add_argument('--params-file', action='append', metavar='FILE',
                   help='a parameter file on top of --config (repeatable, later wins): '
                   'e.g. the calibrated.yaml of identify')
    p.add_argument('--quiet', action='store_true', help='no progress on stderr')
