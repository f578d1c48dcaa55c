"""
Standard QoS overrides on the hot topics (issue 23.9): ``qos_overrides.<topic>.<entity>.<policy>``.

rclpy's `QoSOverridingOptions` (`beam_observer.ros.params.qos_overrides`) on the
sample topics (``outputs``, ``inputs``, ``true_state``) and the results
(``estimate``, ``innovation``, ``error``, ``error_norm_sq``): read-only parameters
whose defaults are the profiles of the package's ``qos.*`` parameters, and a value
given at start changes the QoS the graph sees (``get_publishers_info_by_topic``).
"""

import os
import subprocess
import sys

from beam_observer.testing import Pipeline
import pytest
from rclpy.qos import ReliabilityPolicy
from sensor_msgs.msg import JointState

NS = 'qos_ovr'
BASE = {'modes': 4, 'plant.modes': 4}
ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), '..', '..'))


def _reliability(infos, node):
    return [i.qos_profile.reliability for i in infos if i.node_name == node]


def test_an_override_changes_the_qos_the_graph_sees_and_defaults_are_the_packages(
        ros_context):
    key = f'qos_overrides./{NS}'
    plant = {f'{key}/outputs.publisher.reliability': 'reliable',
             f'{key}/true_state.publisher.history': 'keep_all'}
    observer = {f'{key}/outputs.subscription.reliability': 'reliable',
                f'{key}/estimate.publisher.reliability': 'best_effort'}
    with Pipeline(ros_context, BASE, namespace=NS, plant=plant, observer=observer) as pipe:
        probe = pipe.probe
        errors = pipe.record('error', JointState)
        # the pipeline runs on the overridden profiles (reliable outputs, best-effort estimate)
        assert pipe.spin_until(lambda: len(errors) >= 20, 60), len(errors)
        outputs = probe.get_publishers_info_by_topic(f'/{NS}/outputs')
        assert _reliability(outputs, 'plant_node') == [ReliabilityPolicy.RELIABLE]
        subs = probe.get_subscriptions_info_by_topic(f'/{NS}/outputs')
        assert _reliability(subs, 'observer_node') == [ReliabilityPolicy.RELIABLE]
        # not overridden: the package's profiles (qos.samples sensor_data, qos.inputs reliable)
        true_state = probe.get_publishers_info_by_topic(f'/{NS}/true_state')
        assert _reliability(true_state, 'plant_node') == [ReliabilityPolicy.BEST_EFFORT]
        inputs = probe.get_publishers_info_by_topic(f'/{NS}/inputs')
        assert _reliability(inputs, 'plant_node') == [ReliabilityPolicy.RELIABLE]
        estimate = probe.get_publishers_info_by_topic(f'/{NS}/estimate')
        assert _reliability(estimate, 'observer_node') == [ReliabilityPolicy.BEST_EFFORT]
        # the parameters: declared read-only, the package's profile as the default
        p = pipe.plant
        assert p.get_parameter(f'{key}/outputs.publisher.reliability').value == 'reliable'
        assert p.get_parameter(f'{key}/true_state.publisher.reliability').value == \
            'best_effort'
        assert p.get_parameter(f'{key}/true_state.publisher.history').value == 'keep_all'
        assert p.get_parameter(f'{key}/inputs.publisher.depth').value == \
            p.settings['qos.inputs_depth']
        assert p.get_parameter(f'{key}/true_state.publisher.depth').value == \
            p.settings['qos.depth']
        assert p.describe_parameter(f'{key}/outputs.publisher.reliability').read_only
        m = pipe.monitor
        for topic in ('true_state', 'estimate'):
            assert m.has_parameter(f'{key}/{topic}.subscription.reliability'), topic
        for topic in ('error', 'error_norm_sq'):
            assert m.has_parameter(f'{key}/{topic}.publisher.reliability'), topic
        assert pipe.observer.has_parameter(f'{key}/innovation.publisher.depth')
        assert pipe.observer.has_parameter(f'{key}/inputs.subscription.reliability')


@pytest.mark.parametrize('policy, value', [('reliability', 'bogus'), ('depth', '-1'),
                                           ('depth', '0'), ('depth', '99999999999'),
                                           ('depth', 'abc')])
def test_a_bad_override_is_one_line_and_exit_2(policy, value):
    """Check one line, not the RuntimeError, RCLError or TypeError tracebacks of rclpy."""
    env = dict(os.environ, PYTHONPATH=ROOT)
    run = subprocess.run(
        [sys.executable, '-m', 'beam_observer.ros.observer_node', '--ros-args', '-r',
         f'__ns:=/{NS}', '-p', 'modes:=4', '-p',
         f'qos_overrides./{NS}/outputs.subscription.{policy}:={value}'],
        capture_output=True, text=True, timeout=120, env=env)
    assert run.returncode == 2, (run.returncode, run.stderr[-2000:])
    assert 'Traceback' not in run.stderr, run.stderr[-2000:]
    # every line but the node's log lines ('[INFO] ...', '[OK   ] ...'): the error alone, no
    # Python warning before it (rclpy's UserWarning on a zero keep-last depth, seen with the
    # real `ros2 run`)
    lines = [ln for ln in run.stderr.splitlines() if ln.strip() and not ln.startswith('[')]
    assert len(lines) == 1 and f'qos_overrides./{NS}/outputs.subscription' in lines[0], \
        run.stderr[-2000:]
