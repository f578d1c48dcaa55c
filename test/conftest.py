"""
Shared test configuration: make ``test/`` importable (helper modules) and tune hypothesis.

Nothing here needs ROS: the tests beside this file run where rclpy is not
installed at all (``make test-core``).  The ROS tests live in ``test/ros/``,
whose ``conftest.py`` loads the `beam_observer.testing` fixtures.
"""

import os
import sys

import beam_observer.blas  # noqa: F401  (first: one BLAS thread in the test process)
from hypothesis import settings

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

settings.register_profile('default', deadline=None, print_blob=True)
settings.load_profile('default')
