"""
The plant starts paused until its subscribers are matched (issue 23.1).

``plant.wait_for_subscribers``: no sample (and no /clock) before each of
``outputs``, ``inputs`` and ``true_state`` has its subscriptions, so the
monitor's first matched error is the one at t = 0, the paper's start; with
nobody there the plant says so after ``plant.wait_timeout`` and starts anyway.
"""

import time

from beam_observer.config.settings import Settings
from beam_observer.core.estimator import make_observer
from beam_observer.core.projection import build_plant
from beam_observer.ros.plant_node import PlantNode
from beam_observer.testing import parameters, Pipeline, spin_until
import numpy as np
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from test_observer_node_faults import RecordingLogger

RELIABLE = QoSProfile(depth=10000, reliability=ReliabilityPolicy.RELIABLE)


def test_a_plant_alone_waits_then_starts_anyway_with_one_warning(ros_context):
    node = PlantNode(context=ros_context, namespace='start_alone', parameter_overrides=parameters(
        {'modes': 4, 'plant.modes': 4, 'plant.wait_for_subscribers': 1,
         'plant.wait_timeout': 0.6}))
    log = node._logger = RecordingLogger()
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    try:
        start = time.monotonic()
        spin_until(executor, lambda: False, 0.4)
        assert node.step_index == 0 and node._wall0 is None       # paused
        assert spin_until(executor, lambda: node.step_index > 0, 10)
        waited = time.monotonic() - start
        assert waited >= 0.6, waited
        warnings = [t for level, t in log.lines if level == 'warning']
        assert len(warnings) == 1, log.lines
        topics = ('outputs', 'inputs', 'true_state')
        assert all(f'{topic} (0)' in warnings[0] for topic in topics)
        assert 'starting anyway' in warnings[0] and 'plant.wait_timeout' in warnings[0]
    finally:
        executor.remove_node(node)
        node.destroy_node()
        executor.shutdown()


def _initial_errors(values):
    """``|z_N(0)|^2`` of the initial guess, and the error once the sample at 0 is folded in."""
    st = Settings(values)
    setup = build_plant(st, 1.0 / st['plant.rate'], 'paper')
    system = st.system()
    n = system.n_modes
    z = setup.true_state()
    half = z.size // 2
    zn = np.concatenate([z[:n], z[half:half + n]])
    obs = make_observer(system, st)
    obs.correct(setup.plant.output())
    e1 = zn - obs.state
    return float(zn @ zn), float(e1 @ e1)


def test_the_first_matched_error_is_the_initial_one(ros_context):
    # observer.publish: sample, as the demo runs it: the timer on simulated time first
    # fires at t = h and may fold the samples at 0 and h in one tick, publishing only the
    # later (stop 24's test_demo failure; a colcon-stage failure of stop 26's CI)
    values = {'modes': 8, 'plant.modes': 24, 'plant.wait_for_subscribers': 1,
              'observer.publish': 'sample'}
    with Pipeline(ros_context, values, namespace='start_matched') as pipe:
        errors = pipe.record('error', JointState, qos=RELIABLE, transform=lambda m: (
            m.header.stamp.sec * 10**9 + m.header.stamp.nanosec,
            float(np.sum(np.square(m.position)) + np.sum(np.square(m.velocity)))))
        assert pipe.spin_until(lambda: len(errors.messages) >= 50, 60)
        # the monitor's own first match (what it and the demo count the orders from)
        mon_stamp, mon_first = pipe.monitor.first_stamp, pipe.monitor.first
    start, first = _initial_errors(values)
    assert mon_stamp == 0, mon_stamp                          # t = 0: nothing lost
    np.testing.assert_allclose(mon_first, first, rtol=1e-9)   # the paper's start, corrected once
    assert 0.99 * start < mon_first <= start                  # the initial guess's error
    # the test's own subscription to `error` (created with the nodes) got it too
    stamp, e2 = errors.messages[0]
    assert stamp == 0, errors.messages[:3]
    np.testing.assert_allclose(e2, first, rtol=1e-9)
