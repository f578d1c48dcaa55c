"""
The console scripts: one BLAS thread first, then the program's own ``main``.

The node modules import numpy at the top, so a thread limit set inside
their ``main()`` would come too late; these wrappers set it (see
`beam_observer.blas`) before the node module is imported.
``setup.py`` points every console script here (the installed executables
are found by `beam_observer.ros.executables.find_executable`).
"""

import importlib
from typing import Callable, Optional

from beam_observer import blas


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


def composed_node() -> Optional[int]:
    """``composed_node``: `beam_observer.ros.composed.main` through `ros.runner`."""
    return _node('composed_node')


def cli() -> Optional[int]:
    """``beam-observer``: `beam_observer.cli.main`."""
    return _run('beam_observer.cli')
