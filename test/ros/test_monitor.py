"""The monitor: bounded matching buffers, freshness, one source per topic, short echoes."""

import time

from beam_observer.core import matching
from beam_observer.ros import monitor_node
from beam_observer.ros.messages import joint_state, ns_to_stamp
from beam_observer.ros.observer_node import ObserverNode
from beam_observer.testing import parameters, Pipeline
from diagnostic_msgs.msg import DiagnosticArray
import numpy as np
import pytest
from rcl_interfaces.msg import Log
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64

NS = 1_000_000_000
MS = 1_000_000
RELIABLE = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
STALE = b'\x03'
_COUNTER = iter(range(10 ** 6))


def _names(n=4):
    return [f'mode_{j + 1}' for j in range(n)]


def _state(stamp, value, n=4):
    """Return the serialized JointState of `n` modes at `value` (the monitor takes bytes)."""
    return serialize_message(joint_state(stamp, _names(n), np.full(n, value),
                                         np.full(n, value)))


def _status(statuses, concern):
    (found,) = [s for s in statuses if s.name.endswith(f': {concern}')]
    return found


@pytest.fixture
def lone_monitor(ros_context):
    """Yield a monitor on simulated time and a probe that publishes /clock, nothing else."""
    with Pipeline(ros_context, {'modes': 4}, nodes=('monitor',),
                  namespace=f'mon_{next(_COUNTER)}') as pipe:
        pipe.clock = pipe.probe.create_publisher(Clock, '/clock', 10)
        yield pipe


def _set_clock(pipe, t_ns):
    pipe.clock.publish(Clock(clock=ns_to_stamp(t_ns)))
    assert pipe.spin_until(lambda: pipe.monitor.get_clock().now().nanoseconds == t_ns, 5)


def test_estimates_lagging_beyond_the_buffer_are_reported_stale_and_buffers_stay_bounded(
        lone_monitor):
    """Estimates 25 s behind the true state: bounded buffer, STALE, 'can never match'."""
    mon = lone_monitor.monitor
    _set_clock(lone_monitor, 33 * NS)
    for k in range(4000):          # 4 s of true states at 1 kHz, estimates 25 s older
        mon.on_true(_state(29 * NS + k * MS, 1.0), {'publication_sequence_number': k + 1})
        mon.on_estimate(_state(4 * NS + k * MS, 0.0), {'publication_sequence_number': k + 1})
    assert mon.matches == 0
    stamps = list(mon.true.store)
    assert len(stamps) <= matching.KEEP
    assert stamps[-1] - stamps[0] <= matching.KEEP_TIME * NS
    assert mon.true.dropped >= 4000 - matching.KEEP
    assert len(mon.estimates) == 0 and mon.estimates.late == 4000
    statuses = mon.diagnostic_statuses()
    error = _status(statuses, 'error')
    assert error.level == STALE
    assert 'estimate lags true_state by 25.000 s' in error.message, error.message
    assert 'can never match' in error.message
    buffers = _status(statuses, 'buffers')
    assert buffers.level == b'\x01' and 'dropped' in buffers.message
    values = {kv.key: kv.value for kv in buffers.values}
    assert values['true_state.length'] == str(len(stamps))
    assert values['estimate.length'] == '0'
    # and the next report, with nothing dropped in between, is OK again
    assert _status(mon.diagnostic_statuses(), 'buffers').level == b'\x00'


def test_matched_error_is_fresh_then_stale_in_node_time_and_in_wall_time(lone_monitor):
    """OK while matches come; STALE when the node clock moves on or the wall clock does."""
    pipe, mon = lone_monitor, lone_monitor.monitor
    _set_clock(pipe, 10 * NS)
    for k in range(5):
        info = {'publication_sequence_number': k + 1}
        mon.on_true(_state(10 * NS + k * MS, 1.0), info)
        mon.on_estimate(_state(10 * NS + k * MS, 0.5), info)
    assert mon.matches == 5 and mon.last == pytest.approx(8 * 0.25)
    error = _status(mon.diagnostic_statuses(), 'error')
    assert error.level == b'\x00', error.message
    # node clock 2 s on (simulation running, nothing matching): stale at once
    _set_clock(pipe, 12 * NS)
    error = _status(mon.diagnostic_statuses(), 'error')
    assert error.level == STALE, error.message
    assert 'no match for 2.0 s (node clock)' in error.message, error.message
    # matches again: fresh
    for k in range(5, 8):
        info = {'publication_sequence_number': k + 1}
        mon.on_true(_state(12 * NS + k * MS, 1.0), info)
        mon.on_estimate(_state(12 * NS + k * MS, 0.5), info)
    assert _status(mon.diagnostic_statuses(), 'error').level == b'\x00'
    # /clock stopped: the node clock stands still, the wall clock does not
    pipe.spin_until(lambda: False, monitor_node.STALE_AFTER + 0.3)
    assert mon.get_clock().now().nanoseconds == 12 * NS
    error = _status(mon.diagnostic_statuses(), 'error')
    assert error.level == STALE, error.message
    assert 'no usable true_state: nothing received for' in error.message


def test_nothing_received_is_stale_not_ok(lone_monitor):
    error = _status(lone_monitor.monitor.diagnostic_statuses(), 'error')
    assert error.level == STALE and 'no matched stamps yet' in error.message


def test_malformed_bytes_are_rejected_by_reason_and_matching_goes_on(lone_monitor):
    # true_state and estimate are taken raw: bytes no typed publisher would send
    mon = lone_monitor.monitor
    good = _state(3 * NS, 1.0)
    for k, raw in enumerate((b'\x00\x00' + good[2:], good[:20], b'', b'\x00\x01\x00\x00')):
        mon.on_true(raw, {'publication_sequence_number': k + 1})
        mon.on_estimate(raw, {'publication_sequence_number': k + 1})
    assert mon.rejected == {('true_state', 'malformed'): 4, ('estimate', 'malformed'): 4}
    assert mon.last_reject.startswith('estimate: malformed'), mon.last_reject
    mon.on_true(good, {'publication_sequence_number': 5})
    mon.on_estimate(_state(3 * NS, 0.5), {'publication_sequence_number': 5})
    assert mon.matches == 1 and mon.last == pytest.approx(8 * 0.25)


def _info(seq):
    return {'publication_sequence_number': seq}


def test_a_second_publisher_on_estimate_pauses_matching_and_is_named(lone_monitor):
    """Two JointState publishers on estimate (DDS, real sequence numbers): never mixed."""
    pipe, mon = lone_monitor, lone_monitor.monitor
    # the default executor serves the monitor's (msg, info) callbacks (no fallback)
    assert pipe.executor_kind == 'events'
    _set_clock(pipe, 5 * NS)
    ns = pipe.probe.get_namespace()
    import rclpy
    other = rclpy.create_node('fake_observer', namespace=ns, context=pipe.context)
    pipe.executor.add_node(other)
    true_pub = pipe.probe.create_publisher(JointState, 'true_state', RELIABLE)
    est_a = pipe.probe.create_publisher(JointState, 'estimate', RELIABLE)
    errors = pipe.record('error_norm_sq', Float64, transform=lambda m: m.data)
    assert pipe.spin_until(lambda: est_a.get_subscription_count() == 1, 5)
    stamp, sent = [5 * NS], [0]
    source = mon.sources['estimate']

    def send(publishers, value_of):
        for pub in publishers:
            stamp[0] += MS
            true_pub.publish(_state(stamp[0], 1.0))
            for est in pub:
                est.publish(_state(stamp[0], value_of[est]))
        sent[0] += sum(len(pub) for pub in publishers)
        assert pipe.spin_until(lambda: mon.true.newest == stamp[0]
                               and source.received == sent[0], 5), (source.received, sent)

    values = {est_a: 0.9}
    send([[est_a]] * 20, values)
    assert mon.matches == 20
    est_b = other.create_publisher(JointState, 'estimate', RELIABLE)
    values[est_b] = 0.0            # a very different estimate of the same stamps
    assert pipe.spin_until(lambda: mon.sources['estimate'].subscription.get_publisher_count()
                           == 2, 5)
    send([[est_a, est_b]] * 30, values)
    assert mon.sources['estimate'].mixed
    matched = mon.matches
    send([[est_a, est_b]] * 30, values)
    assert mon.matches == matched, 'matched although two streams interleave'
    assert all(e == pytest.approx(4 * 0.01 + 4 * 0.01) for e in errors.messages), \
        sorted(set(errors.messages))
    status = _status(mon.diagnostic_statuses(), 'publishers')
    assert status.level == b'\x02', status.message
    assert status.message.count(f'{ns}/fake_observer (gid ') == 1
    assert status.message.count(f'{ns}/test_probe (gid ') == 1
    assert 'matching paused' in status.message
    # the second publisher goes: matching resumes from the one left
    other.destroy_publisher(est_b)
    assert pipe.spin_until(lambda: mon.sources['estimate'].subscription.get_publisher_count()
                           == 1, 5)
    send([[est_a]] * (matching.CLEAN_RUN + 10), values)
    assert mon.matches > matched and not mon.sources['estimate'].mixed
    assert _status(mon.diagnostic_statuses(), 'publishers').level == b'\x00'
    pipe.executor.remove_node(other)
    other.destroy_node()


def test_a_restarted_publisher_beside_a_silent_one_is_not_called_mixing(lone_monitor):
    """Numbers going back once (a fresh publisher while the old is still matched): a hold only."""
    pipe, mon = lone_monitor, lone_monitor.monitor
    import rclpy
    other = rclpy.create_node('second', namespace=pipe.probe.get_namespace(),
                              context=pipe.context)
    pub_a = pipe.probe.create_publisher(JointState, 'estimate', RELIABLE)
    pub_b = other.create_publisher(JointState, 'estimate', RELIABLE)
    source = mon.sources['estimate']
    assert pipe.spin_until(lambda: source.subscription.get_publisher_count() == 2, 5)
    # direct calls: the numbers of a silent stream and of a fresh one that starts at 1
    assert source.admit(_info(1000)) is False       # a publisher joined: held
    time.sleep(matching.HOLD + 0.05)
    assert source.admit(_info(1001)) is True
    assert source.admit(_info(1)) is False          # went back: held
    for seq in range(2, 6):
        assert source.admit(_info(seq)) is False    # still within the hold
    assert not source.mixed
    time.sleep(matching.HOLD + 0.05)
    assert source.admit(_info(6)) is True and not source.mixed
    # whereas the old stream sending again interleaves with it: mixing
    assert source.admit(_info(1002)) is False and source.admit(_info(7)) is False
    assert source.mixed and source.episodes == 1
    assert source.admit(_info(8)) is False          # paused while two are matched
    for seq in range(9, 9 + matching.CLEAN_RUN):
        assert source.admit(_info(seq)) is False
    # ... until one stream has run alone for QUIET seconds (the other silent)
    time.sleep(matching.QUIET + 0.05)
    assert source.admit(_info(9 + matching.CLEAN_RUN)) is True and not source.mixed
    pipe.probe.destroy_publisher(pub_a)
    other.destroy_publisher(pub_b)
    other.destroy_node()


def test_two_observers_in_one_namespace_are_not_mixed(ros_context):
    """Plant, monitor and two observers (sampled, zoh) both /NS/observer_node: no mixed stream."""
    ns = 'two_observers'
    # the matched plant (plant.modes = modes): the sampled error falls monotonically
    overrides = {'modes': 8, 'plant.modes': 8, 'observer.method': 'sampled'}
    with Pipeline(ros_context, overrides, namespace=ns,
                  plant={'plant.real_time_factor': 5.0}) as pipe:
        errors = pipe.record('error_norm_sq', Float64, transform=lambda m: m.data)
        mon = pipe.monitor
        assert pipe.spin_until(lambda: mon.matches > 200, 60), mon.diagnostic_statuses()
        second = ObserverNode(context=ros_context, namespace=ns, parameter_overrides=parameters(
            {**overrides, 'observer.method': 'zoh', 'use_sim_time': True}))
        pipe.executor.add_node(second)
        source = mon.sources['estimate']
        assert pipe.spin_until(lambda: source.mixed, 30), (source.publishers, source.held)
        assert pipe.spin_until(lambda: source.held > 100, 30)
        matched = mon.matches
        pipe.spin_until(lambda: False, 1.0)
        assert mon.matches == matched
        status = _status(mon.diagnostic_statuses(), 'publishers')
        assert status.level == b'\x02'
        assert status.message.count(f'/{ns}/observer_node (gid ') == 2, status.message
        pipe.spin_until(lambda: False, monitor_node.STALE_AFTER + 0.2)
        error = _status(mon.diagnostic_statuses(), 'error')
        assert error.level == STALE and 'matching paused' in error.message, error.message
        pipe.executor.remove_node(second)
        # the events executor drops a removed node's callbacks at its next spin
        pipe.spin_until(lambda: False, 0.1)
        second.destroy_node()
        assert pipe.spin_until(lambda: mon.matches > matched + 200, 60)
        assert not source.mixed
        e = np.array(errors.messages)
        # the sampled observer alone: ||e||^2 never rises (a zoh estimate mixed in would)
        assert e.size > 300 and np.all(np.diff(e) <= 1e-12 * e[:-1]), np.diff(e).max()
        assert _status(mon.diagnostic_statuses(), 'error').level == b'\x00'
        print(f'two observers: {source.held} estimates held, {e.size} errors published, '
              f'max rise {np.diff(e).max():.2e}')


def test_huge_names_are_cut_in_diagnostics_and_in_log_lines(ros_context, capfd):
    """Eight 1 MB names on inputs (observer) and on true_state (monitor): short echoes."""
    overrides = {'modes': 4, 'qos.samples': 'reliable'}
    with Pipeline(ros_context, overrides, nodes=('observer', 'monitor'),
                  namespace='huge') as pipe:
        diag = pipe.record('/diagnostics', DiagnosticArray, qos=100)
        logs = pipe.record('/rosout', Log, qos=QoSProfile(
            depth=1000, reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL))
        inputs = pipe.probe.create_publisher(JointState, 'inputs', RELIABLE)
        true = pipe.probe.create_publisher(JointState, 'true_state', RELIABLE)
        assert pipe.spin_until(lambda: inputs.get_subscription_count() > 0
                               and true.get_subscription_count() > 0, 5)
        huge = [chr(ord('a') + k) * 1_000_000 for k in range(8)]
        msg = JointState(name=huge, effort=[0.0] * 8, position=[0.0] * 8, velocity=[0.0] * 8)
        assert len(serialize_message(msg)) > 8_000_000
        inputs.publish(msg)
        true.publish(msg)
        obs, mon = pipe.observer, pipe.monitor
        assert pipe.spin_until(lambda: obs.rejected and mon.rejected, 20), (
            obs.rejected, mon.rejected)
        assert obs.rejected == {('inputs', 'wrong_names'): 1}
        assert mon.rejected == {('true_state', 'wrong_names'): 1}
        obs.publish_diagnostics()
        mon.publish_diagnostics()
        names = (obs.get_fully_qualified_name(), mon.get_fully_qualified_name())
        assert pipe.spin_until(lambda: {n for d in diag.messages for s in d.status
                                        for n in names if s.name.startswith(n)} == set(names),
                               10)
        sizes = [len(serialize_message(d)) for d in diag.messages]
        assert max(sizes) < 20_000, sizes
        echoed = [s for d in diag.messages for s in d.status if 'wrong_names' in s.message]
        # the nodes' timers may have published more (each second): all are short
        assert {s.name.split(':')[0] for s in echoed} == set(names), [
            s.message for d in diag.messages for s in d.status]
        for s in echoed:
            assert "8 names ['aaaa" in s.message and '(1000000 chars)' in s.message
            assert len(s.message) <= 400
        assert pipe.spin_until(lambda: sum('rejected a message' in m.msg
                                           for m in logs.messages) >= 2, 10)
        lines = [m.msg for m in logs.messages if 'rejected a message' in m.msg]
        assert max(len(m) for m in lines) < 1000, [len(m) for m in lines]
    err = capfd.readouterr().err
    console = [line for line in err.splitlines() if 'rejected a message' in line]
    assert len(console) == 2 and max(len(line) for line in console) < 1200
    with capfd.disabled():
        print(f'8 MB of names: largest /diagnostics message {max(sizes)} bytes, /rosout '
              f'lines {sorted(len(m) for m in lines)} and console lines '
              f'{sorted(len(line) for line in console)} characters')
