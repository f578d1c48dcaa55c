"""Colcon install layout, and the installed executables as separate processes."""

import os

from beam_observer.messages import stamp_to_ns
from beam_observer.testing import colcon_build, installed_env, NodeProcess, spin_until
import numpy as np
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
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
    """
    Run the three installed executables with --params-file config/beam.yaml in /beam.

    The test's own subscribers see ``error_norm_sq`` fall by orders of magnitude.
    Judged over 8 s of *sample time* (stamps of ``error``), so a loaded machine that
    runs the real-time plant slower than 1 kHz only makes the test take longer.  The
    model predicts a fall of about 5e-9 over any 8 s after the first second; 1e-3 is
    asked, which still holds if a loaded observer loses two samples in three.
    """
    env = installed_env(install_prefix)
    lib = os.path.join(install_prefix, 'lib', 'beam_observer')
    context = rclpy.Context()
    context.init(domain_id=ros_environment)
    node = rclpy.create_node('install_probe', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    norms, stamped = [], []
    reliable = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
    node.create_subscription(Float64, '/beam/error_norm_sq', lambda m: norms.append(m.data),
                             reliable)
    node.create_subscription(JointState, '/beam/error', lambda m: stamped.append(
        (stamp_to_ns(m.header.stamp) / 1e9,
         float(np.sum(np.square(m.position)) + np.sum(np.square(m.velocity))))), reliable)
    procs = [NodeProcess(os.path.join(lib, name),
                         ['-r', '__ns:=/beam', '--params-file', CONFIG],
                         env, str(tmp_path / f'{name}.log'))
             for name in EXECUTABLES]
    try:
        got = spin_until(executor, lambda: len(stamped) > 0 and len(norms) > 0, 30)
        assert got, 'no error topics; logs:\n' + '\n'.join(p.output()[-2000:] for p in procs)
        t_first = stamped[0][0]
        assert spin_until(executor, lambda: stamped[-1][0] - t_first > 8.0, 90), \
            f'sample time advanced only {stamped[-1][0] - t_first:.2f} s'
        assert stamped[-1][1] < 1e-3 * stamped[0][1], (stamped[0], stamped[-1], len(stamped))
        e = np.array(norms)
        assert e[-1] < 1e-3 * e[0], (e[0], e[-1], len(e))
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
