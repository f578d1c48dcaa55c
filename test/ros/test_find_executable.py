"""
`beam_observer.ros.executables.find_executable` finds node executables as ``ros2 run`` does.

Here, not in ``test/test_packaging.py``: the ament index is read through
``ament_index_python``, a ROS package (without it only the virtual
environment is looked in, which ``make test-core`` sees).
"""

import os
import re
import sys

from beam_observer.ros.executables import find_executable
import pytest


def test_find_executable_prefers_the_ament_index_then_the_venv(tmp_path, monkeypatch):
    """As ``ros2 run``: ``<prefix>/lib/<pkg>/<exe>`` of AMENT_PREFIX_PATH, else the venv."""
    prefix = tmp_path / 'install' / 'beam_observer'
    (prefix / 'share' / 'ament_index' / 'resource_index' / 'packages').mkdir(parents=True)
    (prefix / 'share' / 'ament_index' / 'resource_index' / 'packages' / 'beam_observer'
     ).write_text('')
    lib = prefix / 'lib' / 'beam_observer'
    lib.mkdir(parents=True)
    exe = lib / 'observer_node'
    exe.write_text('#!/bin/sh\n')
    exe.chmod(0o755)
    monkeypatch.setenv('AMENT_PREFIX_PATH', str(prefix))
    assert find_executable('observer_node') == str(exe)
    # not installed in that prefix: the venv's copy (or an error naming both places)
    venv = os.path.join(os.path.dirname(sys.executable), 'plant_node')
    if os.access(venv, os.X_OK):
        assert find_executable('plant_node') == venv
    else:
        with pytest.raises(FileNotFoundError, match=re.escape(str(lib / 'plant_node'))):
            find_executable('plant_node')
    monkeypatch.delenv('AMENT_PREFIX_PATH')
    with pytest.raises(FileNotFoundError, match='no executable at ' + re.escape(
            os.path.join(os.path.dirname(sys.executable), 'no_such_node')) + r' \('):
        find_executable('no_such_node')
