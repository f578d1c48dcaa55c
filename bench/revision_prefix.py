"""
A stand-in ament prefix whose node executables run another checkout's ``beam_observer``.

Usage::

    .venv/bin/python bench/revision_prefix.py OUT TREE
    AMENT_PREFIX_PATH=OUT .venv/bin/python bench/bench_control_delay.py --monitor

For the benchmarks that start the nodes through
`beam_observer.ros.executables.find_executable` (``bench_control_delay.py``,
the demo), so that the same bench times two revisions: ``OUT`` gets the
ament index marker of ``beam_observer`` and ``lib/beam_observer/<node>`` for
every console script, each of which runs this Python with ``-P`` (no current
directory on ``sys.path``), the editable finder of this venv removed (as
`bench_node_cpu.ISOLATE`) and `TREE` first on ``sys.path``; it prints the
``beam_observer`` it imported to stderr, so a log shows which revision ran.
Make `TREE` with ``git worktree add --detach TREE REV``.  The nodes' Python
packages (rclpy, numpy, ...) are this venv's.
"""

import os
import shlex
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
if HERE not in sys.path:
    sys.path.insert(0, HERE)

from bench_node_cpu import ISOLATE  # noqa: E402

NODES = ('plant_node', 'observer_node', 'monitor_node', 'controller_node', 'composed_node')


def write_prefix(out, tree, python=sys.executable):
    """
    Write the stand-in prefix `out` for checkout `tree`; return the executables' folder.

    Raises
    ------
    FileNotFoundError
        `tree` has no ``beam_observer/entry.py``.

    """
    tree = os.path.realpath(tree)
    if not os.path.isfile(os.path.join(tree, 'beam_observer', 'entry.py')):
        raise FileNotFoundError(f'{tree}: no beam_observer/entry.py (not a checkout)')
    index = os.path.join(out, 'share', 'ament_index', 'resource_index', 'packages')
    lib = os.path.join(out, 'lib', 'beam_observer')
    os.makedirs(index, exist_ok=True)
    os.makedirs(lib, exist_ok=True)
    open(os.path.join(index, 'beam_observer'), 'w').close()
    for node in NODES:
        code = (ISOLATE + f'sys.path.insert(0, {tree!r}); '
                'import beam_observer, beam_observer.entry as e; '
                'print("beam_observer from", beam_observer.__file__, file=sys.stderr, '
                f'flush=True); sys.exit(e.{node}())')
        path = os.path.join(lib, node)
        with open(path, 'w') as fh:
            fh.write('#!/bin/sh\n'
                     f'exec {shlex.quote(python)} -P -c {shlex.quote(code)} "$@"\n')
        os.chmod(path, 0o755)
    return lib


def main(argv=None):
    """Command line: ``OUT TREE``."""
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 2:
        print('usage: revision_prefix.py OUT TREE', file=sys.stderr)
        return 2
    try:
        lib = write_prefix(*argv)
    except FileNotFoundError as err:
        print(f'revision_prefix.py: error: {err}', file=sys.stderr)
        return 2
    print(f'{lib}: {", ".join(NODES)}; use AMENT_PREFIX_PATH={os.path.abspath(argv[0])}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
