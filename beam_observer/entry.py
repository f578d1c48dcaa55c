"""
The console scripts: one BLAS thread first, then the program's own ``main``.

The node modules import numpy at the top, so a thread limit set inside
their ``main()`` would come too late; these wrappers set it (see
`beam_observer.blas`) before the node module is imported.
``setup.py`` points every console script here.  `find_executable` finds
the installed node executables the way ``ros2 run`` does.
"""

import importlib
import os
import sys
from typing import Callable, Optional

from beam_observer import blas

PACKAGE = 'beam_observer'


def find_executable(name: str, package: str = PACKAGE) -> str:
    """
    Return the path of an installed executable of `package`, as ``ros2 run`` finds it.

    First the ament index (``AMENT_PREFIX_PATH``, set by a workspace's
    ``install/setup.bash``): ``<prefix>/lib/<package>/<name>``, where
    ``colcon build`` installs it.  Then beside ``sys.executable``, where
    ``pip install -e .`` puts it (``make``'s ``.venv/bin``).

    Parameters
    ----------
    name : str
        The executable, e.g. ``observer_node``.
    package : str
        The ROS package.

    Returns
    -------
    str
        An executable file.

    Raises
    ------
    FileNotFoundError
        Neither place has it; the message names both places looked in.

    """
    looked = []
    try:
        from ament_index_python.packages import get_package_prefix
        prefix = get_package_prefix(package)
    except (ImportError, LookupError, OSError, ValueError):
        # no ament_index_python, no AMENT_PREFIX_PATH, or the package not in it
        prefix = None
    if prefix is not None:
        looked.append(os.path.join(prefix, 'lib', package, name))
    looked.append(os.path.join(os.path.dirname(sys.executable), name))
    for path in looked:
        if os.path.isfile(path) and os.access(path, os.X_OK):
            return path
    raise FileNotFoundError(
        f'{name}: no executable at ' + ' or '.join(looked)
        + ' (build a workspace and source install/setup.bash, or pip install -e .)')


def _run(module: str) -> Optional[int]:
    blas.limit()
    main: Callable[[], Optional[int]] = importlib.import_module(module).main
    return main()


def _node(name: str) -> Optional[int]:
    """One BLAS thread, then `beam_observer.ros.runner`'s entry point (signals blocked first)."""
    blas.limit()
    from beam_observer.ros import runner
    return getattr(runner, name)()


def plant_node() -> Optional[int]:
    """``plant_node``: `beam_observer.ros.plant_node.main` through `ros.runner`."""
    return _node('plant_node')


def observer_node() -> Optional[int]:
    """``observer_node``: `beam_observer.ros.observer_node.main` through `ros.runner`."""
    return _node('observer_node')


def monitor_node() -> Optional[int]:
    """``monitor_node``: `beam_observer.ros.monitor_node.main` through `ros.runner`."""
    return _node('monitor_node')


def controller_node() -> Optional[int]:
    """``controller_node``: `beam_observer.ros.controller_node.main` through `ros.runner`."""
    return _node('controller_node')


def cli() -> Optional[int]:
    """``beam-observer``: `beam_observer.cli.main`."""
    return _run('beam_observer.cli')
