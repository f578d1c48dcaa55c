"""
The ROS tests: the `beam_observer.testing` fixtures, for this folder only.

pytest takes ``pytest_plugins`` only from the top-level conftest, and
``test/conftest.py`` must not import rclpy (the tests beside it run without
ROS), so the plugin's fixtures are imported here: a fixture a conftest
defines or imports serves every test below it.  Also makes ``test/ros/``
importable (its helper modules).
"""

import os
import sys

from beam_observer.testing import ros_context, ros_environment  # noqa: F401 (the fixtures)

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
