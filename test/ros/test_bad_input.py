"""Bad input to the nodes: rejected, counted, reported; nothing corrupted; nodes keep running."""

from beam_observer.core.beam import BeamParameters
from beam_observer.core.errors import ParameterError
from beam_observer.core.modal import build_system
from beam_observer.core.plant import ModalPlant
from beam_observer.recorded.cdr import encode_joint_state, parse_joint_state
from beam_observer.ros.messages import joint_state
from beam_observer.ros.observer_node import ObserverNode
from beam_observer.ros.plant_node import PlantNode
from beam_observer.studies.analysis import paper_initial_error
from beam_observer.testing import parameters, Pipeline
from builtin_interfaces.msg import Time
from hypothesis import given, HealthCheck, settings, strategies as st
import numpy as np
from observer_feeder import feeding
import pytest
from rcl_interfaces.srv import SetParameters
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

NS = 1_000_000_000
RELIABLE = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)


@pytest.fixture
def fed(ros_context):
    with feeding(ros_context, 'bad') as feeder:
        yield feeder


def _good_stream(feeder, n=50):
    system = feeder.obs.system
    plant = ModalPlant(system, 1e-3, paper_initial_error(system))
    t = feeder.now
    for _ in range(n):
        t += 1_000_000
        feeder.tick(t)
        feeder.send(joint_state(t, feeder.obs.output_names, plant.output()))
        plant.step()
    feeder.tick(t + 1_000_000)
    return t


BAD = [
    ('wrong_length', lambda n, t: joint_state(t, n, np.zeros(4))),
    ('wrong_names', lambda n, t: joint_state(t, n[::-1], np.zeros(5))),
    ('wrong_names', lambda n, t: joint_state(t, n[:4] + ['curvature_9'], np.zeros(5))),
    ('non_finite', lambda n, t: joint_state(t, n, [0.0, np.nan, 0.0, 0.0, 0.0])),
    ('non_finite', lambda n, t: joint_state(t, n, [0.0, 0.0, np.inf, 0.0, 0.0])),
    ('out_of_range', lambda n, t: joint_state(t, n, [1e300, 0.0, 0.0, 0.0, 0.0])),
    # the observer takes serialized bytes: what no typed publisher would send
    ('malformed', lambda n, t: b'\x00\x00' + encode_joint_state(t, n, np.zeros(5))[2:]),
    ('malformed', lambda n, t: encode_joint_state(t, n, np.zeros(5))[:30]),
    ('malformed', lambda n, t: _lying_count(encode_joint_state(t, n, np.zeros(5)))),
]


def _lying_count(data):
    """Return `data` (a JointState) with its velocity count 10^9: past the end of the bytes."""
    out = bytearray(data)
    off, n = parse_joint_state(data).arrays[0]      # position; the velocity count follows
    end = off + 8 * n
    out[end:end + 4] = (10 ** 9).to_bytes(4, 'little')
    return bytes(out)


@pytest.mark.parametrize('reason, make', BAD)
def test_malformed_outputs_are_rejected_and_reported(fed, reason, make):
    t = _good_stream(fed)
    before, t_est = fed.obs.estimator.observer.state, fed.obs.estimator.time_ns
    fed.send(make(fed.obs.output_names, t + 2_000_000))
    fed.tick(t + 3_000_000)
    np.testing.assert_array_equal(fed.obs.estimator.observer.state, before)
    assert fed.obs.estimator.time_ns == t_est
    assert fed.obs.rejected[('outputs', reason)] == 1
    fed.obs.publish_diagnostics()
    assert fed.pipe.spin_until(lambda: any(
        s.name.endswith('rejected') and s.level == b'\x01' and f'outputs: {reason}' in s.message
        for d in fed.diag for s in d.status), 5)
    # and the node keeps working
    fed.send(joint_state(t + 4_000_000, fed.obs.output_names, np.zeros(5)))
    fed.tick(t + 5_000_000)
    assert fed.obs.estimator.time_ns == t + 4_000_000


def test_old_duplicate_and_future_stamps(fed):
    t = _good_stream(fed)
    state = fed.obs.estimator.observer.state
    names = fed.obs.output_names
    fed.send(joint_state(t, names, np.ones(5)))                       # duplicate
    fed.send(joint_state(t - 5_000_000, names, np.ones(5)))           # older
    fed.send(joint_state(t + 2 * NS, names, np.ones(5)))              # beyond max_future
    fed.tick(t + 2_000_000)
    np.testing.assert_array_equal(fed.obs.estimator.observer.state, state)
    r = fed.obs.rejected
    assert r[('outputs', 'duplicate')] == 1 and r[('outputs', 'old')] == 1
    assert r[('outputs', 'future')] == 1
    # within max_future: waits until due, then is used
    fed.send(joint_state(t + 50_000_000, names, np.zeros(5)))
    fed.tick(t + 3_000_000)
    assert fed.obs.estimator.pending == 1
    fed.tick(t + 51_000_000)
    assert fed.obs.estimator.pending == 0 and fed.obs.estimator.time_ns == t + 50_000_000


def test_malformed_inputs_are_rejected(fed):
    t = _good_stream(fed)
    held = fed.obs.estimator.u_held.copy()
    names = fed.obs.input_names
    for msg in (joint_state(t + 1, names, effort=[1.0, 2.0]),
                joint_state(t + 1, ['force', 'piezo_1', 'piezo_2'], effort=[1.0, 2.0, 3.0]),
                joint_state(t + 1, names, effort=[np.nan, 0.0, 0.0])):
        fed.send(msg, 'inputs')
    fed.tick(t + 5_000_000)
    np.testing.assert_array_equal(fed.obs.estimator.u_held, held)
    assert sum(n for (topic, _), n in fed.obs.rejected.items() if topic == 'inputs') == 3


def test_stale_sensors_give_flagged_open_loop_prediction_or_hold(fed):
    t = _good_stream(fed)
    est = []
    fed.pipe.probe.create_subscription(JointState, 'estimate', est.append, RELIABLE)
    for k in range(1, 120):      # 120 ms without samples (timeout 50 ms)
        fed.tick(t + k * 1_000_000)
    assert fed.obs.stale_since is not None
    flagged = [m for m in est if m.header.frame_id == 'open_loop']
    assert flagged, [m.header.frame_id for m in est[-5:]]
    last = flagged[-1]
    assert last.header.stamp.sec * NS + last.header.stamp.nanosec > t + 60_000_000
    fed.obs.publish_diagnostics()
    assert fed.pipe.spin_until(lambda: any(
        s.name.endswith('inputs') and s.level == b'\x01' and 'stale' in s.message
        for d in fed.diag for s in d.status), 5)
    # hold instead of predict, through the parameter service
    client = fed.pipe.probe.create_client(
        SetParameters, f'{fed.obs.get_fully_qualified_name()}/set_parameters')
    assert fed.pipe.spin_until(client.service_is_ready, 5)
    future = client.call_async(SetParameters.Request(parameters=[
        p.to_parameter_msg() for p in parameters({'observer.stale_behavior': 'hold'})]))
    assert fed.pipe.spin_until(future.done, 5) and future.result().results[0].successful
    est.clear()
    fed.tick(t + 130_000_000)
    fed.tick(t + 131_000_000)
    assert est and all(m.header.frame_id == 'held' for m in est)
    # samples again: not stale, corrected estimates
    fed.send(joint_state(t + 132_000_000, fed.obs.output_names, np.zeros(5)))
    fed.tick(t + 133_000_000)
    assert fed.obs.stale_since is None


def test_time_jump_back_resets_the_estimate(fed):
    _good_stream(fed)
    assert fed.obs.estimator.processed > 0
    fed.tick(NS // 2)      # the clock restarts before the first sample
    assert fed.obs.reset_count == 1
    assert fed.obs.estimator.time_ns is None and fed.obs.estimator.processed == 0
    np.testing.assert_array_equal(fed.obs.estimator.observer.state, np.zeros(16))
    fed.obs.publish_diagnostics()
    assert fed.pipe.spin_until(lambda: any(
        'time jumped back' in s.message for d in fed.diag for s in d.status), 5)
    # samples at the restarted times are accepted again
    fed.send(joint_state(NS // 2 + 1_000_000, fed.obs.output_names, np.zeros(5)))
    fed.tick(NS // 2 + 2_000_000)
    assert fed.obs.estimator.processed == 1


def test_plant_rejects_bad_commands_and_holds_the_previous(ros_context):
    with Pipeline(ros_context, {'modes': 6}, nodes=('plant',), namespace='cmd',
                  plant={'plant.real_time_factor': 5.0}) as pipe:
        plant = pipe.plant
        pub = pipe.probe.create_publisher(Float64MultiArray, 'commands', 10)
        assert pipe.spin_until(lambda: pub.get_subscription_count() > 0, 5)
        pub.publish(Float64MultiArray(data=[1.0, 0.2, 0.3]))    # within plant.input_limits
        assert pipe.spin_until(lambda: plant.command is not None, 5)
        np.testing.assert_array_equal(plant.current_input(0.0), [1.0, 0.2, 0.3])
        for bad in ([1.0, 2.0], [1.0, float('nan'), 3.0], [1.0, 2.0, 3.0, 4.0]):
            pub.publish(Float64MultiArray(data=bad))
        assert pipe.spin_until(lambda: plant.rejected_commands == 3, 5)
        np.testing.assert_array_equal(plant.current_input(0.0), [1.0, 0.2, 0.3])
        steps = plant.step_index
        assert pipe.spin_until(lambda: plant.step_index > steps + 10, 5)


@pytest.mark.parametrize('overrides, name', [
    ({'observer.gains': [6.0, -1.0, 6.0, 6.0, 6.0]}, 'observer.gains'),
    ({'observer.gains': [6.0, 6.0]}, 'observer.gains'),
    ({'beam.sensor_positions': [0.075, 2.0]}, 'beam.sensor_positions'),
    ({'beam.sensor_positions': [0.0, 0.7]}, 'beam.sensor_positions'),
    ({'beam.sensor_positions': [1.378, 0.7]}, 'beam.sensor_positions'),
    ({'beam.patch_starts': [1.3], 'beam.patch_ends': [1.4]}, 'patch'),
    ({'beam.body_position': 1.875}, 'beam.body_position'),
    ({'modes': 0}, 'modes'),
    ({'observer.rate': -5.0}, 'observer.rate'),
    ({'observer.method': 'rk4'}, 'observer.method'),
    ({'beam.body_position': 0.9375, 'beam.sensor_positions': [], 'observer.gains': [6.0]},
     'allow_unobservable'),
])
def test_invalid_start_parameters_name_the_parameter(ros_context, overrides, name):
    """In process: construction raises ParameterError (runner.run turns it into exit 2)."""
    with pytest.raises(ParameterError, match=name.replace('.', r'\.')):
        ObserverNode(context=ros_context, namespace='badstart',
                     parameter_overrides=parameters(overrides))


def test_unobservable_modes_are_allowed_on_request(ros_context):
    node = ObserverNode(context=ros_context, namespace='unobs', parameter_overrides=parameters(
        {'beam.body_position': 0.9375, 'beam.sensor_positions': [], 'observer.gains': [6.0],
         'allow_unobservable': True, 'modes': 6}))
    assert node.report['assumption_4'].modes == (2, 4, 6)
    node.destroy_node()
    PlantNode(context=ros_context, namespace='unobs', parameter_overrides=parameters(
        {'modes': 6})).destroy_node()


def test_runtime_invalid_values_are_refused_for_what_they_are(ros_context):
    with Pipeline(ros_context, {'modes': 6}, nodes=('observer',), namespace='rt') as pipe:
        node = pipe.observer.get_fully_qualified_name()
        client = pipe.probe.create_client(SetParameters, f'{node}/set_parameters')
        assert pipe.spin_until(client.service_is_ready, 5)

        def set_(name, value):
            fut = client.call_async(SetParameters.Request(parameters=[
                p.to_parameter_msg() for p in parameters({name: value})]))
            assert pipe.spin_until(fut.done, 5)
            return fut.result().results[0]

        r = set_('beam.sensor_positions', [0.075, 2.5, 1.1, 1.5])   # structural: read-only
        assert not r.successful and 'read-only parameter: beam.sensor_positions' in r.reason
        r = set_('observer.gains', [6.0, 6.0])      # run-time, invalid for what it is
        assert not r.successful and '5 values' in r.reason
        r = set_('observer.rate', -1.0)
        assert not r.successful and 'observer.rate' in r.reason
        r = set_('observer.sensor_timeout', float('nan'))
        assert not r.successful and 'observer.sensor_timeout' in r.reason
        r = set_('beam.length', 2.5)          # valid but structural
        assert not r.successful and 'read-only' in r.reason
        assert pipe.observer.settings.beam.sensor_positions == (0.075, 0.716, 1.128, 1.555)


# -- property: arbitrary JointState messages never break the observer ------------------
names = st.lists(st.sampled_from(['body_displacement', 'curvature_1', 'curvature_2',
                                  'curvature_3', 'curvature_4', 'x', '', 'mode_1']),
                 max_size=7)
values = st.lists(st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                            st.floats(-1e-310, 1e-310), st.just(1e308)), max_size=7)
stamps = st.tuples(st.integers(0, 2 ** 31 - 1), st.integers(0, 999_999_999))


@pytest.fixture(scope='module')
def lone_observer(ros_environment):
    import rclpy
    context = rclpy.Context()
    context.init(domain_id=ros_environment)
    node = ObserverNode(context=context, namespace='prop',
                        parameter_overrides=parameters({'modes': 8}))
    yield node
    node.destroy_node()
    context.try_shutdown()


@settings(max_examples=300, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.lists(st.tuples(st.booleans(), names, values, stamps), min_size=1, max_size=12),
       st.integers(0, 2 ** 31 - 1))
def test_arbitrary_joint_states_never_raise_or_corrupt(lone_observer, messages, now_s):
    """Random lengths, names, NaN, huge and denormal values, random stamps; then a tick."""
    node = lone_observer
    system = build_system(BeamParameters(), 8)
    good_names = list(system.output_names)
    for is_output, nm, vals, (sec, nsec) in messages:
        msg = JointState()
        msg.header.stamp = Time(sec=sec, nanosec=nsec)
        msg.name = good_names if (nm == [] and len(vals) == 5) else nm
        if is_output:
            msg.position = vals
            node.on_outputs(serialize_message(msg))     # (the node takes bytes)
        else:
            msg.effort = vals
            node.on_inputs(serialize_message(msg))
    node.estimator.advance(now_s * NS)
    obs = node.estimator.observer
    assert np.all(np.isfinite(obs.xi)) and np.all(np.isfinite(obs.eta))
    assert np.all(np.isfinite(node.estimator.u_held))
    node.estimator.reset()


@settings(max_examples=300, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.lists(st.tuples(st.booleans(), st.binary(max_size=200)), min_size=1, max_size=12))
def test_arbitrary_bytes_never_raise_or_corrupt(lone_observer, blobs):
    """Any bytes on ``outputs`` or ``inputs`` (a raw take hands them over as they came)."""
    node = lone_observer
    before = sum(node.rejected.values())
    for is_output, blob in blobs:
        (node.on_outputs if is_output else node.on_inputs)(blob)
    # nothing is a valid sample of the right names: every blob is refused, and counted
    assert sum(node.rejected.values()) == before + len(blobs)
    assert node.estimator.pending == 0
    obs = node.estimator.observer
    assert np.all(np.isfinite(obs.xi)) and np.all(np.isfinite(obs.eta))
