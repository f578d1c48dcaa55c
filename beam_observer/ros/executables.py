"""
Find the package's installed node executables the way ``ros2 run`` does (`find_executable`).

Used by the demo (`beam_observer.ros.demo`), the test harness
(`beam_observer.testing`) and the benchmarks that start nodes as processes.
"""

import os
import sys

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
