"""
The plant node: actuator limits, command semantics, and falling behind the clock.

Issue 9.5: a finite command beyond ``plant.input_limits`` is clipped (the
pipeline survives ``[1e15, 0, 0]``).  Issue 10.3: a command holds until the
next one or ``plant.command_timeout``, also after its publisher is gone
(``ros2 topic pub --once``), and adds to the generator.  Issue 10.7: a plant
that cannot keep up reports its lag in /diagnostics.
"""

import contextlib
import time

from beam_observer.config.settings import input_limits, Settings
from beam_observer.core.errors import ParameterError
from beam_observer.core.plant import input_vector
from beam_observer.ros.plant_node import LAG_WARN, PlantNode
from beam_observer.testing import parameters, Pipeline
from diagnostic_msgs.msg import DiagnosticArray
import numpy as np
import pytest
from rcl_interfaces.srv import SetParameters
import rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, Float64MultiArray

# what `ros2 topic pub` uses: reliable, volatile, keep last
PUB_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE)
DT = 1e-3


def _inputs(pipe):
    """Record (sample time in s, u) of every ``inputs`` message."""
    return pipe.record('inputs', JointState, qos=QoSProfile(
        depth=10000, reliability=ReliabilityPolicy.RELIABLE),
        transform=lambda m: (m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec,
                             np.array(m.effort)))


@contextlib.contextmanager
def _command_publisher(pipe, name):
    """Yield ``(node, publisher)``: a node `name` of its own, its ``commands`` pub matched."""
    node = rclpy.create_node(name, namespace=pipe.probe.get_namespace(), context=pipe.context)
    pipe.executor.add_node(node)
    try:
        pub = node.create_publisher(Float64MultiArray, 'commands', PUB_QOS)
        assert pipe.spin_until(lambda: pub.get_subscription_count() > 0, 10)
        yield node, pub
    finally:
        pipe.executor.remove_node(node)
        node.destroy_node()


def _publish_once(pipe, data, linger=0.0):
    """
    Publish one command from a node of its own, then destroy that publisher and node.

    What ``ros2 topic pub --once`` does: wait for the subscription, publish
    once (reliable), keep alive for `linger` wall seconds, exit.
    """
    with _command_publisher(pipe, 'one_shot_pub') as (node, pub):
        pub.publish(Float64MultiArray(data=list(data)))
        if linger:
            pipe.spin_until(lambda: False, linger)
        node.destroy_publisher(pub)
    # the message was sent before the publisher went: the plant must take it
    assert pipe.spin_until(lambda: pipe.plant.command is not None
                           and np.array_equal(pipe.plant.command, data), 10)
    assert pipe.spin_until(lambda: pipe.plant.sub_commands.get_publisher_count() == 0, 10)


def _run_for(pipe, seconds, timeout=60):
    """Spin until the plant has advanced `seconds` of simulated time."""
    target = pipe.plant.plant.time + seconds
    assert pipe.spin_until(lambda: pipe.plant.plant.time >= target, timeout), \
        f'the plant reached only {pipe.plant.plant.time:.3f} s of {target:.3f} s'


# -- 9.5: actuator limits ----------------------------------------------------------
def test_default_limits_are_a_shaker_and_a_piezo_patch():
    st = Settings()
    np.testing.assert_array_equal(input_limits(st), [44.5, 0.34, 0.34])
    three = Settings({'beam.patch_starts': [0.2, 0.9, 1.6], 'beam.patch_ends': [0.35, 1.0, 1.75]})
    np.testing.assert_array_equal(input_limits(three), [44.5, 0.34, 0.34, 0.34])
    own = Settings({'plant.input_limits': [10.0, 0.1, 0.2]})
    np.testing.assert_array_equal(input_limits(own), [10.0, 0.1, 0.2])


@pytest.mark.parametrize('values, name', [
    ({'plant.input_limits': [1.0]}, 'plant.input_limits'),
    ({'plant.input_limits': [1.0, 0.1, 0.1, 0.1]}, 'plant.input_limits'),
    ({'plant.input_limits': [0.0, 0.1]}, 'plant.input_limits'),
    ({'plant.input_limits': [-1.0, 0.1]}, 'plant.input_limits'),
    ({'plant.input_limits': [float('inf'), 0.1]}, 'plant.input_limits'),
    ({'plant.input_limits': [float('nan'), 0.1]}, 'plant.input_limits'),
    ({'plant.input_limits': [1e15, 0.1]}, 'plant.input_limits'),
    ({'plant.input.amplitude': 45.0}, 'plant.input.amplitude'),
    ({'plant.input.amplitude': -45.0, 'plant.input.kind': 'step'}, 'plant.input.amplitude'),
    ({'plant.input.channel': 1}, 'plant.input.amplitude'),          # 1 N m > 0.34 N m
    ({'plant.input_limits': [0.5, 0.1]}, 'plant.input.amplitude'),  # 1 N > 0.5 N
    ({'plant.command_timeout': -1.0}, 'plant.command_timeout'),
    ({'plant.command_timeout': float('nan')}, 'plant.command_timeout'),
    ({'plant.command_timeout': float('inf')}, 'plant.command_timeout'),
    ({'plant.max_catch_up': 0}, 'plant.max_catch_up'),
    ({'plant.max_catch_up': 1001}, 'plant.max_catch_up'),
])
def test_limits_and_the_generator_amplitude_are_checked(values, name):
    with pytest.raises(ParameterError, match=name.replace('.', r'\.')):
        Settings(values)


def test_amplitude_beyond_a_limit_is_fine_while_the_generator_is_off():
    Settings({'plant.input.kind': 'command', 'plant.input.amplitude': 1e4})
    Settings({'plant.input.kind': 'zero', 'plant.input.amplitude': 1e4})


def test_generator_beyond_the_limits_is_refused_at_start_and_at_run_time(ros_context):
    with pytest.raises(ParameterError, match=r'plant\.input\.amplitude'):
        PlantNode(context=ros_context, namespace='amp', parameter_overrides=parameters(
            {'modes': 6, 'plant.input.amplitude': 100.0}))
    with Pipeline(ros_context, {'modes': 6}, nodes=('plant',), namespace='amp') as pipe:
        node = pipe.plant.get_fully_qualified_name()
        client = pipe.probe.create_client(SetParameters, f'{node}/set_parameters')
        assert pipe.spin_until(client.service_is_ready, 10)

        def set_(**values):
            fut = client.call_async(SetParameters.Request(parameters=[
                p.to_parameter_msg() for p in parameters(
                    {k.replace('__', '.'): v for k, v in values.items()})]))
            assert pipe.spin_until(fut.done, 10)
            return fut.result().results[0]

        r = set_(plant__input__amplitude=50.0)
        assert not r.successful and 'plant.input.amplitude' in r.reason and '44.5' in r.reason
        r = set_(plant__input_limits=[0.5, 0.1])       # below the running 1 N sine
        assert not r.successful and 'plant.input.amplitude' in r.reason
        assert pipe.plant.settings['plant.input.amplitude'] == 1.0
        np.testing.assert_array_equal(pipe.plant.limits, [44.5, 0.34, 0.34])
        r = set_(plant__input_limits=[20.0, 0.2])
        assert r.successful, r.reason
        np.testing.assert_array_equal(pipe.plant.limits, [20.0, 0.2, 0.2])


def test_huge_command_is_clipped_and_the_pipeline_recovers(ros_context):
    """[1e15, 0, 0] once, then zeros: the observer keeps accepting outputs and converges."""
    # the matched plant (plant.modes = modes): the error falls without a spillover floor
    with Pipeline(ros_context, {'modes': 8, 'plant.modes': 8}, namespace='huge',
                  plant={'plant.real_time_factor': 20.0}) as pipe:
        errors = pipe.record('error_norm_sq', Float64, transform=lambda m: m.data)
        inputs = _inputs(pipe)
        pub = pipe.probe.create_publisher(Float64MultiArray, 'commands', PUB_QOS)
        assert pipe.spin_until(lambda: pub.get_subscription_count() > 0, 10)
        _run_for(pipe, 0.3)
        pub.publish(Float64MultiArray(data=[1e15, 0.0, 0.0]))
        assert pipe.spin_until(lambda: pipe.plant.command is not None, 10)
        _run_for(pipe, 0.2)
        pub.publish(Float64MultiArray(data=[0.0, 0.0, 0.0]))
        assert pipe.spin_until(lambda: not np.any(pipe.plant.command), 10)
        after = len(errors)
        _run_for(pipe, 6.0, timeout=240)
        obs = pipe.observer
        assert sum(n for (topic, reason), n in obs.rejected.items() if topic == 'outputs') == 0, \
            obs.rejected
        assert pipe.spin_until(lambda: pipe.monitor.last_stamp is not None and
                               pipe.monitor.last_stamp >= (pipe.plant.plant.time - 0.5) * 1e9,
                               30)
        assert obs.estimator.processed > 5000
        e = np.array(errors.messages)
        assert len(e) > after + 1000
        assert e[-1] < 1e-5 * e[after], (e[after], e[-1])
        assert e[-1] < 1e-5 * pipe.monitor.first
        u = np.array([m[1] for m in inputs.messages])
        # what the actuators delivered: the sine plus the command, clipped at 44.5 N
        assert np.all(np.abs(u) <= [44.5, 0.34, 0.34])
        assert np.abs(u[:, 0]).max() == 44.5
        assert pipe.plant.clipped_commands == 1 and pipe.plant.saturated_steps > 100
        print(f'1e15 command: max |u_0| {np.abs(u[:, 0]).max():g} N, '
              f'{pipe.plant.saturated_steps} samples saturated, outputs rejected 0, '
              f'||e||^2 {e[after]:.3e} after the command -> {e[-1]:.3e} at '
              f'{pipe.plant.plant.time:.1f} s ({len(e) - after} matches)')


# -- 10.3: commands ----------------------------------------------------------------
def test_one_shot_command_holds_after_its_publisher_is_gone(ros_context):
    """`ros2 topic pub --once`: a reliable publisher that publishes once and is destroyed."""
    with Pipeline(ros_context, {'modes': 6}, nodes=('plant',), namespace='once',
                  plant={'plant.input.kind': 'command',
                         'plant.real_time_factor': 5.0}) as pipe:
        inputs = _inputs(pipe)
        _run_for(pipe, 0.2)
        assert pipe.plant.command is None
        _publish_once(pipe, [2.0, 0.1, -0.2])
        start = pipe.plant.plant.time          # the command arrived at or before this
        _run_for(pipe, 1.5)
        u = np.array([m[1] for m in inputs.messages])
        t = np.array([m[0] for m in inputs.messages]) - pipe.plant.t0_ns * 1e-9
        # zero until the first command (the generator is off), the command from then on
        assert len(u) > 1500
        np.testing.assert_array_equal(u[t < start - 0.05], 0.0)
        assert np.all((u == 0.0).all(axis=1) | (u == [2.0, 0.1, -0.2]).all(axis=1))
        held = u[t > start - 1e-9]
        assert len(held) > 1400
        np.testing.assert_array_equal(held, np.tile([2.0, 0.1, -0.2], (len(held), 1)))
        assert pipe.plant.source() == 'commands'


def test_command_outlives_a_keep_alive_publisher_and_a_new_one_revives_nothing(ros_context):
    """`--keep-alive`: the value holds after the publisher exits; the next one replaces it."""
    with Pipeline(ros_context, {'modes': 6}, nodes=('plant',), namespace='alive',
                  plant={'plant.input.kind': 'command',
                         'plant.real_time_factor': 5.0}) as pipe:
        plant = pipe.plant
        _publish_once(pipe, [1.0, 0.0, 0.0], linger=0.3)
        _run_for(pipe, 0.5)
        np.testing.assert_array_equal(plant.current_input(plant.plant.time), [1.0, 0.0, 0.0])
        _publish_once(pipe, [3.0, 0.0, 0.0], linger=0.3)
        _run_for(pipe, 0.2)
        inputs = _inputs(pipe)
        # a third publisher appears and stays silent: the latest command (3) holds, the
        # earlier one (1) never comes back
        with _command_publisher(pipe, 'silent_pub'):
            _run_for(pipe, 0.5)
            u = np.array([m[1] for m in inputs.messages])
            assert len(u) > 300
            np.testing.assert_array_equal(u[:, 0], 3.0)


def test_command_timeout_returns_to_zero_and_the_old_command_never_comes_back(ros_context):
    with Pipeline(ros_context, {'modes': 6}, nodes=('plant',), namespace='tmo',
                  plant={'plant.input.kind': 'zero', 'plant.command_timeout': 0.2,
                         'plant.real_time_factor': 5.0}) as pipe:
        plant = pipe.plant
        inputs = _inputs(pipe)
        _run_for(pipe, 0.1)
        _publish_once(pipe, [1.5, 0.0, 0.0])
        _run_for(pipe, 0.5)
        assert plant.command is None and plant.timed_out_commands == 1
        # a new publisher matches: nothing revives the timed-out command
        with _command_publisher(pipe, 'late_pub') as (_, pub):
            _run_for(pipe, 0.3)
            u = np.array([m[1] for m in inputs.messages])
            # exactly 0.2 s of samples at 1 kHz carried the command, all else is zero
            assert (u[:, 0] == 1.5).sum() == 200
            assert np.all((u[:, 0] == 1.5) | (u[:, 0] == 0.0)) and np.all(u[:, 1:] == 0.0)
            on = np.flatnonzero(u[:, 0] == 1.5)
            assert on[-1] - on[0] == 199
            assert np.all(u[on[-1] + 1:, 0] == 0.0) and len(u) - on[-1] > 250
            # the new publisher's command takes effect (and times out in turn)
            pub.publish(Float64MultiArray(data=[0.0, 0.1, 0.0]))
            assert pipe.spin_until(lambda: plant.command is not None, 10)
            np.testing.assert_array_equal(plant.current_input(plant.plant.time), [0.0, 0.1, 0.0])
            _run_for(pipe, 0.3)
            assert plant.command is None and plant.timed_out_commands == 2


def test_commands_add_to_the_generator_and_the_sum_is_clipped(ros_context):
    """A controller's commands and the generator's disturbance act together."""
    with Pipeline(ros_context, {'modes': 6}, nodes=('plant',), namespace='add',
                  plant={'plant.real_time_factor': 5.0}) as pipe:
        plant = pipe.plant
        _publish_once(pipe, [0.5, 0.1, 0.0])
        inputs = _inputs(pipe)
        _run_for(pipe, 0.6)
        assert plant.source() == 'generator + commands'
        t0 = plant.t0_ns * 1e-9
        for stamp, u in inputs.messages:
            sine = input_vector(plant.signals, 3, round((stamp - t0) / DT) * DT)
            np.testing.assert_allclose(u, sine + [0.5, 0.1, 0.0], rtol=0, atol=1e-12)
        assert plant.saturated_steps == 0
        # 44 N + a 1 N sine saturates at 44.5 N near its crests
        _publish_once(pipe, [44.0, 0.0, 0.0])
        inputs.messages.clear()
        _run_for(pipe, 0.6)
        u = np.array([m[1] for m in inputs.messages])[:, 0]
        assert u.max() == 44.5 and u.min() < 43.1 and plant.saturated_steps > 50
        assert plant.clipped_commands == 0       # the command alone was within the limits


# -- 10.7: falling behind the clock --------------------------------------------------
def _lag_statuses(pipe):
    diag = pipe.record('/diagnostics', DiagnosticArray, qos=100)
    name = pipe.plant.get_fully_qualified_name() + ': lag'

    def latest():
        found = [s for m in diag.messages for s in m.status if s.name == name]
        return found[-1] if found else None
    return latest


@pytest.mark.parametrize('catch_up', [1, 50])
def test_overloaded_plant_reports_its_lag_and_recovery(ros_context, monkeypatch, catch_up):
    """
    Wall-clock plant at 1 kHz whose step takes 3 ms: it falls behind and says so.

    When the load goes, a plant allowed to catch up (``plant.max_catch_up``
    50) does and says so; one that is not (the default, 1) stays behind.
    """
    with Pipeline(ros_context, {'modes': 6}, nodes=('plant',), namespace=f'lag{catch_up}',
                  sim_time=False, plant={'plant.max_catch_up': catch_up}) as pipe:
        plant = pipe.plant
        warned = _logged_warnings(monkeypatch, plant)
        latest = _lag_statuses(pipe)
        step = plant.plant.step

        def slow_step(u=None):
            time.sleep(0.003)
            step(u)
        monkeypatch.setattr(plant.plant, 'step', slow_step)
        assert pipe.spin_until(lambda: latest() is not None and latest().level[0] == 1
                               and 'behind the clock' in latest().message, 20)
        assert plant.behind
        values = {kv.key: kv.value for kv in latest().values}
        assert float(values['lag_s']) > LAG_WARN
        assert float(values['steps_per_wall_s']) < 400        # at most 333 with 3 ms steps
        assert float(values['requested_steps_per_wall_s']) == 1000.0
        assert any('run on simulated time (plant.publish_clock)' in w for w in warned), warned
        # independent check: the newest sample time is that far behind the node clock
        behind = (plant.get_clock().now().nanoseconds - plant.t0_ns) * 1e-9 - plant.plant.time
        assert behind > LAG_WARN
        print(f'overloaded (max_catch_up {catch_up}): {latest().message}; '
              f'clock - newest stamp {behind:.2f} s')
        monkeypatch.setattr(plant.plant, 'step', step)        # the load goes away
        if catch_up == 1:
            lag = float(values['lag_s'])
            pipe.spin_until(lambda: False, 2.0)
            plant.publish_diagnostics()
            assert pipe.spin_until(lambda: float(
                {kv.key: kv.value for kv in latest().values}['lag_s']) >= lag, 10)
            assert plant.behind and latest().level[0] == 1
            print(f'load gone, no catch-up: {latest().message}')
            return
        assert pipe.spin_until(lambda: not plant.behind, 30)
        assert pipe.spin_until(lambda: latest().level[0] == 0, 10)
        values = {kv.key: kv.value for kv in latest().values}
        assert float(values['lag_s']) < LAG_WARN
        assert float(values['max_lag_s']) > LAG_WARN
        print(f'load gone: {latest().message}, max lag {values["max_lag_s"]} s')


def _logged_warnings(monkeypatch, node):
    """Return the list that collects `node`'s logged warnings from now on (still logged)."""
    seen, logger = [], node.get_logger()

    class Logger:
        def warning(self, message, **kwargs):
            seen.append(message)
            return logger.warning(message, **kwargs)

        def __getattr__(self, name):
            return getattr(logger, name)
    monkeypatch.setattr(node, 'get_logger', Logger)
    return seen


def test_sim_time_plant_reports_the_real_time_factor_it_misses(ros_context, monkeypatch):
    """/clock at 1000x real time at 1 kHz cannot be done: lag and achieved steps reported."""
    with Pipeline(ros_context, {'modes': 6}, nodes=('plant',), namespace='lagsim',
                  plant={'plant.real_time_factor': 1000.0}) as pipe:
        plant = pipe.plant
        warned = _logged_warnings(monkeypatch, plant)
        latest = _lag_statuses(pipe)
        assert pipe.spin_until(lambda: latest() is not None and latest().level[0] == 1, 20)
        values = {kv.key: kv.value for kv in latest().values}
        assert 'behind 1000x real time' in latest().message
        assert float(values['lag_s']) > LAG_WARN
        assert float(values['requested_steps_per_wall_s']) == 1e6
        wall, sim = float(values['wall_time_s']), float(values['sim_time_s'])
        assert float(values['steps_per_wall_s']) == pytest.approx(sim / DT / wall, rel=0.05)
        assert plant.behind
        # on simulated time the advice is not "run on simulated time" (seen under launch
        # with controller:=true, which runs on /clock)
        (line,) = [w for w in warned if 'behind 1000x real time' in w]
        assert 'only slower' in line and 'run on simulated time' not in line, line
        print(f'sim time at 1000x: {latest().message}')


def test_a_change_refused_after_the_validation_changes_nothing(ros_context):
    """Validated in the on-set callback, applied in the post-set one: a later refusal keeps all."""
    from rcl_interfaces.msg import SetParametersResult
    node = PlantNode(context=ros_context, namespace='postset',
                     parameter_overrides=parameters({'modes': 6}))
    try:
        signals, limits = node.signals, node.limits.copy()
        # rclpy runs the on-set callbacks in list order: this one comes after the node's own
        node._on_set_parameters_callbacks.append(
            lambda params: SetParametersResult(successful=False, reason='a later refusal'))
        change = parameters({'plant.input.kind': 'sine', 'plant.input.amplitude': 2.0,
                             'plant.input_limits': [10.0, 1.0, 1.0]})
        res = node.set_parameters_atomically(change)
        assert not res.successful and res.reason == 'a later refusal', res.reason
        assert node.signals == signals and node.settings['plant.input.amplitude'] != 2.0
        np.testing.assert_array_equal(node.limits, limits)
        node._on_set_parameters_callbacks.pop()
        res = node.set_parameters_atomically(change)
        assert res.successful, res.reason
        assert node.signals[0].kind == 'sine' and node.signals[0].amplitude == 2.0
        np.testing.assert_array_equal(node.limits, [10.0, 1.0, 1.0])
        assert node.settings['plant.input.amplitude'] == 2.0
    finally:
        node.destroy_node()


# -- 22.2: the plant on serialized messages ------------------------------------------
def test_malformed_serialized_commands_are_rejected_and_the_previous_one_holds(ros_context):
    # `commands` is taken raw: bytes a typed subscription would never hand over
    # (big-endian CDR, truncated, a data length past the end) are rejected as
    # malformed, counted, and the command in force holds.
    with Pipeline(ros_context, {'modes': 6}, nodes=('plant',), namespace='rawcmd',
                  plant={'plant.input.kind': 'command',
                         'plant.real_time_factor': 5.0}) as pipe:
        _publish_once(pipe, [1.5, 0.0, 0.0])
        good = bytes(serialize_message(Float64MultiArray(data=[9.0, 0.0, 0.0])))
        lying = bytearray(good)
        lying[12:16] = (10 ** 6).to_bytes(4, 'little')     # no dims; data count: 1e6
        with _command_publisher(pipe, 'raw_pub') as (node, pub):
            for raw in (b'\x00\x00' + good[2:], good[:10], bytes(lying)):
                before = pipe.plant.rejected_commands
                pub.publish(raw)
                assert pipe.spin_until(lambda: pipe.plant.rejected_commands > before, 10)
        np.testing.assert_array_equal(pipe.plant.command, [1.5, 0.0, 0.0])


def test_per_sample_topics_without_subscribers_are_skipped_then_sent_to_a_late_one(
        ros_context):
    with Pipeline(ros_context, {'modes': 6}, nodes=('plant',), namespace='skip',
                  plant={'plant.real_time_factor': 5.0}) as pipe:
        _run_for(pipe, 0.2)
        skipped = pipe.plant.unsubscribed_skips
        assert skipped >= 3 * 150              # three topics, nobody listening
        inputs = _inputs(pipe)
        assert pipe.spin_until(lambda: pipe.plant.pub_inputs.get_subscription_count() > 0, 10)
        _run_for(pipe, 0.5)
        t = np.array([m[0] for m in inputs.messages])
        assert len(t) > 400
        # from the first sample it got on, every sample: consecutive stamps
        np.testing.assert_allclose(np.diff(t), DT, atol=1e-7)
        # outputs and true_state still have no subscriber and are still skipped
        assert pipe.plant.unsubscribed_skips >= skipped + 2 * 400


def test_a_subscriber_that_leaves_stops_the_publishes(ros_context):
    """A subscriber's leave is noticed within `Subscribed`'s 0.2 s: the topic is skipped again."""
    with Pipeline(ros_context, {'modes': 6}, nodes=('plant',), namespace='leave',
                  plant={'plant.real_time_factor': 1.0}) as pipe:
        inputs = _inputs(pipe)
        assert pipe.spin_until(lambda: pipe.plant.pub_inputs.get_subscription_count() > 0, 10)
        _run_for(pipe, 0.2)
        assert len(inputs.messages) > 100
        pipe.probe.destroy_subscription(inputs.subscription)
        pipe.spin_until(lambda: False, 0.3)          # past the period a "yes" is kept
        skipped, steps = pipe.plant.unsubscribed_skips, pipe.plant.step_index
        _run_for(pipe, 0.2)
        # every step from now on skips inputs, outputs and true_state: 3 per step
        assert pipe.plant.unsubscribed_skips - skipped == 3 * (pipe.plant.step_index - steps)
