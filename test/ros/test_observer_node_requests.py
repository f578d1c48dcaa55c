"""
observer_node's ``~/reset`` and ``~/set_state`` (issue 23.8), one log line per call (23.10).

Driven through the middleware from a client node: the observer-only
pipeline of `observer_feeder` (simulated time from the test).
"""

from beam_observer.ros.messages import joint_state
from beam_observer.ros.params import AppliedLog
from beam_observer.testing import spin_until
import numpy as np
from observer_feeder import feeding
import pytest
from rcl_interfaces.srv import SetParameters
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger
from test_observer_node_faults import RecordingLogger


@pytest.fixture
def fed(ros_context):
    with feeding(ros_context, 'obsreq') as feeder:
        yield feeder


def _call(fed, srv_type, service, request):
    client = fed.pipe.probe.create_client(srv_type, service)
    try:
        assert spin_until(fed.pipe.executor, client.service_is_ready, 10)
        future = client.call_async(request)
        assert spin_until(fed.pipe.executor, future.done, 10)
        return future.result()
    finally:
        fed.pipe.probe.destroy_client(client)


def test_reset_service_returns_to_the_initial_guess_and_is_counted(fed):
    obs = fed.obs
    fed.stream(5)
    obs.estimator.observer.xi = np.full(obs.system.n_modes, 0.25)   # far from the guess
    res = _call(fed, Trigger, f'{obs.get_fully_qualified_name()}/reset', Trigger.Request())
    assert res.success and 'initial guess' in res.message
    xi, eta = obs.estimator.observer.estimate()
    assert not np.any(xi) and not np.any(eta)
    assert obs.estimator.requested_resets == 1 and obs.reset_count == 0
    got = fed.statuses(fed.publish_diagnostics())
    assert got['requests'].message.startswith('1 resets (~/reset), 0 states set')
    assert {v.key: v.value for v in got['requests'].values}['requested_resets'] == '1'


def test_set_state_sets_the_estimate_and_bad_states_are_refused(fed):
    obs = fed.obs
    fed.stream(3)
    names = obs.mode_names
    n = len(names)
    pub = fed.pipe.probe.create_publisher(
        JointState, f'{obs.get_fully_qualified_name()}/set_state',
        QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
    assert fed.pipe.spin_until(lambda: pub.get_subscription_count() > 0, 5)
    xi, eta = np.linspace(0.1, 0.2, n), np.linspace(-0.3, 0.3, n)
    bad = [joint_state(0, names[::-1], xi, eta),                 # wrong names
           joint_state(0, names, xi[:-1], eta),                  # wrong length
           joint_state(0, names, xi, np.where(np.arange(n) == 2, np.nan, eta))]
    for msg in bad:
        before = sum(obs.rejected.values())
        pub.publish(msg)
        assert fed.pipe.spin_until(lambda: sum(obs.rejected.values()) > before, 5)
    assert {r for (t, r) in obs.rejected if t == 'set_state'} == {
        'wrong_names', 'wrong_length', 'non_finite'}
    assert obs.estimator.states_set == 0
    pub.publish(joint_state(0, names, xi, eta))
    assert fed.pipe.spin_until(lambda: obs.estimator.states_set == 1, 5)
    got_xi, got_eta = obs.estimator.observer.estimate()
    np.testing.assert_array_equal(got_xi, xi)
    np.testing.assert_array_equal(got_eta, eta)
    got = fed.statuses(fed.publish_diagnostics())
    assert '1 states set' in got['requests'].message
    assert 'set_state' in got['rejected'].message or got['rejected'].level != 0


def test_a_loaded_dump_logs_parameters_applied_once_per_call(fed):
    """``ros2 param load``: one set_parameters call with many parameters, one line."""
    obs = fed.obs
    log = obs._logger = RecordingLogger()
    fed.stream(2)
    names = ['observer.gains', 'observer.sensor_timeout', 'observer.reorder_window',
             'observer.max_future', 'diagnostics.period']
    params = [Parameter(name, value=obs.get_parameter(name).value) for name in names]
    params[0] = Parameter('observer.gains', value=[5.0] * 5)
    res = _call(fed, SetParameters, f'{obs.get_fully_qualified_name()}/set_parameters',
                SetParameters.Request(parameters=[p.to_parameter_msg() for p in params]))
    assert all(r.successful for r in res.results), [r.reason for r in res.results]
    fed.pipe.spin_until(lambda: False, 0.2)
    applied = [t for _, t in log.lines if t.startswith('parameters applied')]
    assert len(applied) == 1, log.lines
    assert 'observer.gains = [5.0, 5.0, 5.0, 5.0, 5.0]' in applied[0], applied
    assert list(obs.estimator.observer.gamma) == [5.0] * 5
    assert isinstance(obs.applied_log, AppliedLog) and obs.applied_log.lines == 1
