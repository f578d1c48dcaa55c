"""Colcon install layout, and the installed executables as separate processes."""

import os
import time

from beam_observer.testing import colcon_build, installed_env, NodeProcess, spin_until
import numpy as np
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float64

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CONFIG = os.path.join(ROOT, 'config', 'beam.yaml')
EXECUTABLES = ('plant_node', 'observer_node', 'monitor_node')


@pytest.fixture(scope='module')
def install_prefix(tmp_path_factory):
    """Build the package once with colcon in a temporary workspace."""
    return colcon_build(ROOT, str(tmp_path_factory.mktemp('ws')))


def test_colcon_install_layout(install_prefix):
    """``ros2 run`` looks in lib/<pkg>; the ament index marker and share files exist."""
    for name in EXECUTABLES:
        path = os.path.join(install_prefix, 'lib', 'beam_observer', name)
        assert os.access(path, os.X_OK), path
    share = os.path.join(install_prefix, 'share')
    assert os.path.exists(os.path.join(share, 'ament_index', 'resource_index', 'packages',
                                       'beam_observer'))
    for rel in ('package.xml', 'config/beam.yaml', 'launch/beam_observer.launch.py'):
        assert os.path.exists(os.path.join(share, 'beam_observer', rel)), rel


def test_installed_nodes_as_processes_converge(install_prefix, ros_environment, tmp_path):
    """The three installed executables, --params-file config/beam.yaml, in namespace /beam.

    The test's own subscriber sees ``error_norm_sq`` fall by orders of magnitude
    (real time, 1 kHz; the model predicts a factor 1e-2 per 2 s at large t).
    """
    env = installed_env(install_prefix)
    lib = os.path.join(install_prefix, 'lib', 'beam_observer')
    context = rclpy.Context()
    context.init(domain_id=ros_environment)
    node = rclpy.create_node('install_probe', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    values = []
    node.create_subscription(Float64, '/beam/error_norm_sq', lambda m: values.append(
        (time.monotonic(), m.data)), QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
    procs = [NodeProcess(os.path.join(lib, name),
                         ['-r', '__ns:=/beam', '--params-file', CONFIG],
                         env, str(tmp_path / f'{name}.log'))
             for name in EXECUTABLES]
    try:
        got = spin_until(executor, lambda: len(values) > 0, 30)
        assert got, 'no error_norm_sq; logs:\n' + '\n'.join(p.output()[-2000:] for p in procs)
        t_first = values[0][0]
        spin_until(executor, lambda: values[-1][0] - t_first > 5.0, 15)
        e = np.array([v for _, v in values])
        assert values[-1][0] - t_first > 4.0, len(values)
        assert e[-1] < 1e-3 * e[0], (e[0], e[-1], len(e))
        half = len(e) // 2
        assert np.median(e[half:]) < 1e-1 * np.median(e[:half])
        for p in procs:
            assert p.proc.poll() is None, p.output()
    finally:
        codes = [p.stop() for p in procs]
        node.destroy_node()
        executor.shutdown()
        context.try_shutdown()
    assert codes == [0, 0, 0], [p.output()[-1500:] for p in procs]


def test_installed_node_refuses_bad_parameters(install_prefix, ros_environment, tmp_path):
    """An invalid parameter: exit status 2 and one line naming it, no traceback."""
    env = installed_env(install_prefix)
    exe = os.path.join(install_prefix, 'lib', 'beam_observer', 'observer_node')
    for args, name in ((['-p', 'observer.gains:=[6.0, -1.0, 6.0, 6.0, 6.0]'], 'observer.gains'),
                       (['-p', 'beam.sensor_positions:=[0.075, 2.5]'], 'beam.sensor_positions'),
                       (['-p', 'observer.method:=euler'], 'observer.method'),
                       (['-p', 'modes:=0'], 'modes')):
        p = NodeProcess(exe, ['--params-file', CONFIG, *args], env,
                        str(tmp_path / 'bad.log'))
        p.proc.wait(60)
        out = p.output()
        p.stop()
        assert p.proc.returncode == 2, out
        lines = [line for line in out.strip().splitlines() if line]
        assert len(lines) == 1 and name in lines[0] and 'Traceback' not in out, out
