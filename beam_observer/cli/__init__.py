"""
Command line: ``beam-observer modes | simulate | decay | tune | noise | spillover | control``.

Recorded data: ``beam-observer replay | record | play | synthesize`` (rosbag2 bags),
``beam-observer identify`` (the beam's parameters from a recording).

The package by command family: `beam_observer.cli.model` (modes, simulate,
spillover, decay, tune, noise), `beam_observer.cli.recorded` (replay, record,
play, synthesize, recover, identify), `beam_observer.cli.control` (control);
`beam_observer.cli.common` holds what they share.

Reads the same ROS 2 parameter file as the nodes (``config/beam.yaml``: the
``/**`` block, then an ``observer_node`` block if any); flags override it.
Errors in the configuration print one line and exit with status 2.
"""

import argparse
import sys

from beam_observer.cli import control, model, recorded
from beam_observer.config.options import check_cli
from beam_observer.core.errors import ParameterError, translated

# The model's argument names as the flags that set them (`main`; a command whose
# flag differs translates first, e.g. ``modes`` of the atlas as ``--modes-max``).
MODEL_FLAGS = {'dt': '--dt', 'gains': '--gains', 'method': '--method', 'methods': '--method',
               'spec': '--gains-grid', 'modes': '--modes', 'n_modes': '--modes'}


def build_parser():
    """Build the argparse parser (exposed for documentation and tests)."""
    parser = argparse.ArgumentParser(prog='beam-observer', description=__doc__.split('\n')[0])
    sub = parser.add_subparsers(dest='command', required=True)
    model.add_parsers(sub)
    recorded.add_parsers(sub)
    control.add_parser(sub)
    recorded.add_identify_parser(sub)
    return parser


def main(argv=None):
    """Entry point of ``beam-observer`` and ``python -m beam_observer``."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        check_cli(args)                      # hostile options: one line, before any work
        with translated(MODEL_FLAGS):        # what the model names by argument, by flag
            return args.func(args)
    except ParameterError as err:
        print(f'beam-observer: error: {err}', file=sys.stderr)
        return 2


if __name__ == '__main__':
    sys.exit(main())
