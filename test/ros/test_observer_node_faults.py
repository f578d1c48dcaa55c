"""
observer_node: honest status when the clock stops, throttled logs, refusal text (9.9, 10.6).

The node is fed by a test publisher that also drives /clock (simulated
time), as in test_bad_input.py.
"""

import time

from beam_observer.core.status import LogThrottle
from diagnostic_msgs.msg import DiagnosticStatus
import numpy as np
from observer_feeder import feeding
import pytest

NS = 1_000_000_000
STALE = DiagnosticStatus.STALE


class RecordingLogger:
    """Stands in for the node's logger: keeps (severity, text)."""

    def __init__(self):
        self.lines = []

    def _add(self, level):
        return lambda text, *a, **k: self.lines.append((level, text))

    def __getattr__(self, name):
        if name in ('info', 'warning', 'warn', 'error', 'debug', 'fatal'):
            return self._add(name)
        raise AttributeError(name)


@pytest.fixture
def fed(ros_context):
    with feeding(ros_context, 'obsfault') as feeder:
        yield feeder


def test_stopped_clock_is_reported_stale_not_ok(fed):
    """/clock stops: nothing is published, and the rate and estimate statuses say so."""
    fed.stream()
    fed.publish_diagnostics()                      # the rate meter starts a period here
    fed.pipe.spin_until(lambda: False, 1.3)        # no /clock: no timer tick at all
    fed.diag.clear()
    got = fed.statuses(fed.publish_diagnostics())
    assert got['rate'].level == STALE and 'nan' not in got['rate'].message, got['rate']
    assert got['inputs'].level == DiagnosticStatus.WARN
    assert 'nothing published' in got['inputs'].message, got['inputs'].message
    assert 'publishing the open-loop' not in got['inputs'].message
    # the clock runs again and outputs come: fresh, OK
    fed.stream()
    fed.publish_diagnostics()
    fed.stream(5)
    fed.diag.clear()
    got = fed.statuses(fed.publish_diagnostics())
    assert got['inputs'].level == DiagnosticStatus.OK, got['inputs'].message
    assert got['estimate'].level == DiagnosticStatus.OK
    assert got['queues'].level == DiagnosticStatus.OK and 'inputs 0' in got['queues'].message


def test_stale_and_flowing_logs_are_throttled_and_refusals_name_the_reason_once(fed):
    log = fed.obs._logger = RecordingLogger()
    start = time.monotonic()
    fed.stream()
    for _ in range(5):                              # stale, then flowing again, five times
        fed.tick(fed.now + 80_000_000)
        assert fed.obs.stale_since is not None
        fed.stream(2)
        assert fed.obs.stale_since is None
    assert time.monotonic() - start < 5.0           # all within one throttle period
    stale = [t for _, t in log.lines if 'stale' in t]
    flowing = [t for _, t in log.lines if 'outputs flowing again' in t]
    assert len(stale) == 1 and len(flowing) == 1, log.lines
    fed.send_sample(fed.now + 2 * NS)                      # beyond observer.max_future
    refused = [t for _, t in log.lines if t.startswith('rejected a message')]
    assert refused and 'future: stamp' in refused[0] and 'future: future' not in refused[0]
    assert 'future: future' not in fed.obs.last_reject_reason


def test_log_throttle_counts_what_it_suppresses():
    now = [0.0]
    throttle = LogThrottle(5.0, clock=lambda: now[0])
    assert throttle('stale') == 0
    for t in (1.0, 2.0, 4.9):
        now[0] = t
        assert throttle('stale') is None
    assert throttle('flowing') == 0                 # per kind
    now[0] = 5.1
    assert throttle('stale') == 3                   # the next line says how many were dropped
    assert throttle('stale') is None


def test_non_finite_estimate_is_reset_logged_once_and_an_error(fed):
    log = fed.obs._logger = RecordingLogger()
    fed.stream()
    fed.obs.estimator.observer.xi[2] = np.inf          # however it got there
    fed.stream(3)
    fed.obs.estimator.observer.xi[2] = np.nan
    fed.stream(3)
    assert fed.obs.estimator.nonfinite_resets == 2
    assert np.all(np.isfinite(fed.obs.estimator.observer.state))
    errors = [t for level, t in log.lines if level == 'error']
    assert len(errors) == 1 and 'non-finite' in errors[0], log.lines
    got = fed.statuses(fed.publish_diagnostics())
    assert got['estimate'].level == DiagnosticStatus.ERROR
    assert '2 non-finite' in got['estimate'].message


def test_method_switch_before_the_kalman_dwell_is_refused(fed):
    from rclpy.parameter import Parameter
    fed.stream()
    res = fed.obs.set_parameters([Parameter('observer.method', value='kalman')])[0]
    assert res.successful, res.reason
    fed.stream(3)
    res = fed.obs.set_parameters([Parameter('observer.method', value='sampled')])[0]
    assert not res.successful and 'try again in' in res.reason, res.reason
    assert fed.obs.estimator.observer.method == 'kalman'
    assert fed.obs.get_parameter('observer.method').value == 'kalman'


def test_a_change_refused_after_the_validation_changes_nothing(ros_context):
    """Validated in the on-set callback, applied in the post-set one: a later refusal keeps all."""
    from beam_observer.ros.observer_node import ObserverNode
    from beam_observer.testing import parameters
    from rcl_interfaces.msg import SetParametersResult
    node = ObserverNode(context=ros_context, namespace='postset',
                        parameter_overrides=parameters({'modes': 6}))
    try:
        est = node.estimator
        gamma = est.observer.gamma.copy()
        period = node.diag_timer.timer_period_ns
        # rclpy runs the on-set callbacks in list order: this one comes after the node's own
        node._on_set_parameters_callbacks.append(
            lambda params: SetParametersResult(successful=False, reason='a later refusal'))
        change = parameters({'observer.gains': [3.0] * 5, 'diagnostics.period': 0.5,
                             'observer.reorder_window': 0.02})
        res = node.set_parameters_atomically(change)
        assert not res.successful and res.reason == 'a later refusal', res.reason
        np.testing.assert_array_equal(est.observer.gamma, gamma)
        assert node.settings.gains.tolist() == gamma.tolist() == list(
            node.get_parameter('observer.gains').value)
        assert node.diag_timer.timer_period_ns == period
        assert est.reorder_window_ns == int(round(node.settings['observer.reorder_window'] * NS))
        res = node.set_parameters([parameters({'observer.method': 'kalman'})[0]])[0]
        assert not res.successful and est.observer.method == 'sampled'
        node._on_set_parameters_callbacks.pop()
        # nothing refuses: the node and its parameters agree on the new values
        res = node.set_parameters_atomically(change)
        assert res.successful, res.reason
        np.testing.assert_array_equal(est.observer.gamma, [3.0] * 5)
        assert node.settings.gains.tolist() == [3.0] * 5
        assert node.diag_timer.timer_period_ns == 500_000_000
        assert est.reorder_window_ns == 20_000_000
    finally:
        node.destroy_node()
