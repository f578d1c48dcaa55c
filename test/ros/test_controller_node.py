"""
``controller_node`` (issue 14): parameters, refusals, the command stream's rules.

The loop rules are tested on a lone controller fed by the test's own
``estimate`` publisher and the test's own ``/clock`` (simulated time the test
sets, no plant): what it commands, when it stops, what it counts.  The
clock only moves when the test moves it, so a command's delay (the node's
clock against the estimate's stamp) is what the test chose, however loaded
the machine.  The closed loop with the plant is in
``test_controller_loop.py``.
"""

import math
import os

from beam_observer.config.settings import coerce, runtime_names, Settings
from beam_observer.core.errors import ParameterError
from beam_observer.recorded.cdr import encode_joint_state, parse_joint_state
from beam_observer.ros.controller_node import ControllerNode, WALL_STALE
from beam_observer.ros.messages import joint_state
from beam_observer.testing import node_executable, NodeProcess, parameters, Pipeline
from diagnostic_msgs.msg import DiagnosticArray
import numpy as np
import pytest
from rcl_interfaces.srv import SetParameters
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), '..', '..'))
CONFIG = os.path.join(ROOT, 'config', 'beam.yaml')
RELIABLE = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
N = 6
# A design the check passes: N = 6 against the matched 6-mode plant (the spillover
# check against 100 modes is what test_destabilising_design_* is about).
# A stale estimate stops the commands: 2 s (not 50 ms) so that a test process stalled by
# the machine's load does not make the test's own feed stale where that is not the point.
# This design is predicted stable at command delays 1 and 2, unstable from 3 (+12 1/s):
# controller.max_delay 2.
LONE = {'modes': N, 'controller.check_modes': N, 'controller.mode_weights': [1e3],
        'controller.input_weights': [1.0, 100.0], 'observer.publish': 'sample',
        'controller.estimate_timeout': 2.0, 'controller.max_delay': 2}
Z = np.concatenate([1.0 / np.arange(1, N + 1), 0.5 / np.arange(1, N + 1)])


# -- the schema -------------------------------------------------------------------------
def test_controller_parameters_have_ranges_and_only_its_own_change_at_run_time():
    assert runtime_names('controller') == {
        'controller.enabled', 'controller.limits', 'controller.estimate_timeout',
        'controller.max_delay', 'diagnostics.period'}
    for name, bad in (('controller.mode_weights', [-1.0]), ('controller.mode_weights', [2e9]),
                      ('controller.input_weights', [0.0]),
                      ('controller.input_weights', [-1.0]), ('controller.limits', [0.0]),
                      ('controller.limits', [2e4]), ('controller.check_modes', 0),
                      ('controller.estimate_timeout', 0.0), ('controller.enabled', 1),
                      ('controller.max_delay', 0), ('controller.max_delay', 21),
                      ('controller.max_delay', 2.5),
                      ('plant.damping_ratio', -0.01), ('plant.damping_ratio', 1.0),
                      ('plant.damping_ratio', math.nan)):
        with pytest.raises(ParameterError, match=name.replace('.', r'\.')):
            coerce(name, bad)
    assert coerce('plant.damping_ratio', 0.02) == 0.02


@pytest.mark.parametrize('values, name, words', [
    ({'controller.limits': [50.0, 0.34]}, 'controller.limits', '44.5'),
    ({'controller.limits': [10.0, 0.5]}, 'controller.limits', '0.34'),
    ({'plant.input_limits': [20.0, 0.34]}, 'controller.limits', '20'),
    ({'controller.mode_weights': []}, 'controller.mode_weights', 'a weight > 0'),
    ({'controller.mode_weights': [0.0]}, 'controller.mode_weights', 'a weight > 0'),
    ({'modes': 2, 'controller.mode_weights': [0.0, 0.0, 5.0]}, 'controller.mode_weights',
     'of the 2 modes'),
    ({'controller.input_weights': [1.0, 2.0, 3.0, 4.0]}, 'controller.input_weights', '3 values'),
    ({'controller.check_modes': 8}, 'controller.check_modes', 'modes = 16'),
    ({'observer.publish': 'timer'}, 'observer.publish', 'reorder_window'),
])
def test_cross_checks_name_the_controller_parameter(values, name, words):
    with pytest.raises(ParameterError) as err:
        Settings({'observer.publish': 'sample', **values}, node='controller')
    assert err.value.name == name and words in str(err.value), err.value
    Settings({'controller.limits': [20.0, 0.1], 'observer.publish': 'sample'},
             node='controller')      # within: fine


def test_mode_weights_one_for_all_or_the_first_modes():
    from beam_observer.config.settings import mode_weights
    sample = {'observer.publish': 'sample'}
    st = Settings({'controller.mode_weights': [5.0, 1.0, 2.0], **sample}, node='controller')
    assert mode_weights(st).tolist() == [5.0, 1.0, 2.0] + [0.0] * 13
    st = Settings({'controller.mode_weights': [3.0], **sample}, node='controller')
    assert mode_weights(st).tolist() == [3.0] * 16
    assert mode_weights(Settings({'modes': 3, **sample}, node='controller')).tolist() == \
        [10.0] * 3
    assert mode_weights(Settings(sample, node='controller')).tolist() == \
        [10.0] * 4 + [0.0] * 12


def _one_line_exit_2(args, name, tmp_path, words=()):
    exe = node_executable('controller_node')
    p = NodeProcess(exe, ['--params-file', CONFIG, '-p', 'observer.publish:=sample', *args],
                    log_path=str(tmp_path / 'bad.log'))
    code = p.wait(120)
    out = p.output()
    lines = [line for line in out.strip().splitlines() if line]
    assert code == 2, out
    assert len(lines) == 1 and name in lines[0] and 'Traceback' not in out, out
    for word in words:
        assert word in lines[0], lines[0]
    return lines[0]


def test_bad_controller_parameters_exit_2_with_one_line(ros_environment, tmp_path):
    # config/beam.yaml's /**/controller_node block sets observer.publish: sample, and a
    # node's own block wins over -p (rcl applies it after /**): a later file's block wins
    timer = tmp_path / 'timer.yaml'
    timer.write_text('/**/controller_node:\n  ros__parameters:\n    observer:\n'
                     '      publish: timer\n')
    _one_line_exit_2(['--params-file', str(timer)], 'observer.publish', tmp_path)
    _one_line_exit_2(['-p', 'controller.limits:=[50.0, 0.34]'], 'controller.limits', tmp_path,
                     ('plant.input_limits',))
    _one_line_exit_2(['-p', 'controller.check_modes:=0'], 'controller.check_modes', tmp_path)
    _one_line_exit_2(['-p', 'controller.mode_weights:=[1.0, -1.0]'], 'controller.mode_weights',
                     tmp_path)


def test_destabilising_design_is_refused_at_start_with_one_line(ros_environment, tmp_path):
    """
    A high-gain design on N = 6 against 100 plant modes: the check predicts growth.

    (w = 1e8 per mode: |K| about 1.5e3; the sampled closed loop with the one-sample
    command delay has a spectral abscissa of about +2.5e3 1/s, ten or so plant modes
    destabilised.)  The executable exits 2 with one line that says what it found.
    """
    line = _one_line_exit_2(['-p', 'modes:=6', '-p', 'controller.mode_weights:=[1e8]',
                             '-p', 'controller.check_modes:=100'],
                            'controller.mode_weights', tmp_path,
                            ('destabilised', 'spectral abscissa', '100 plant modes'))
    abscissa = float(line.split('spectral abscissa ')[1].split(' ')[0])
    assert abscissa > 1.0, line
    # in-process, the same refusal (what Pipeline raises), naming the modes it found
    from beam_observer.core.command_policy import ControllerDesign
    with pytest.raises(ParameterError, match=r'controller\.mode_weights.*\d+ destabilised \('):
        ControllerDesign.from_settings(Settings({'modes': 6, 'controller.mode_weights': [1e8],
                                                 'observer.publish': 'sample'},
                                                node='controller'))
    # the low-gain design of the other tests passes on the matched plant
    design = ControllerDesign.from_settings(Settings(LONE, node='controller'))
    assert design.report.stable and design.report.spectral_abscissa < 0


# -- the loop, fed by the test ------------------------------------------------------------
H_NS = 1_000_000          # the sample period h = 1 / observer.rate (1 kHz)


class Feed:
    """
    The test's estimate publisher, its ``/clock`` and the controller's command stream.

    On a simulated-time pipeline the clock is the test's: it starts at `START_NS`
    and moves only in `send` (by `period` before each estimate) and `settle`.
    On a wall-clock pipeline (with a plant) estimates are stamped by the probe's clock.
    """

    START_NS = 1000 * 10 ** 9

    def __init__(self, pipe):
        self.pipe = pipe
        self.sim = pipe.controller.get_parameter('use_sim_time').value
        self.now_ns = self.START_NS
        if self.sim:
            self.clock = pipe.probe.create_publisher(Clock, '/clock', 10)
            self.set_clock(self.now_ns)
        self.pub = pipe.probe.create_publisher(JointState, 'estimate', RELIABLE)
        self.commands = pipe.record('commands', Float64MultiArray, RELIABLE,
                                    transform=lambda m: np.array(m.data))
        self.stamped = pipe.record('commands_stamped', JointState, RELIABLE)
        self.diag = pipe.record('/diagnostics', DiagnosticArray, 100)
        self.names = [f'mode_{j}' for j in range(1, N + 1)]
        assert pipe.spin_until(lambda: self.pub.get_subscription_count() > 0
                               and pipe.controller.pub_commands.get_subscription_count() > 0
                               and pipe.controller.pub_stamped.get_subscription_count() > 0,
                               20)

    def set_clock(self, t_ns):
        """Publish ``/clock`` = `t_ns` until the controller's clock reads it."""
        self.now_ns = int(t_ns)
        msg = Clock()
        msg.clock.sec, msg.clock.nanosec = divmod(self.now_ns, 10 ** 9)
        ctl = self.pipe.controller
        for _ in range(1000):           # (the clock subscription is best effort)
            self.clock.publish(msg)
            if self.pipe.spin_until(lambda: ctl.get_clock().now().nanoseconds == self.now_ns,
                                    0.01):
                return
        raise AssertionError(f'the controller clock did not reach {self.now_ns} ns')

    def send(self, count, z=Z, status='corrected', age=0.0, period=0.004, age_ns=None):
        """
        Publish `count` estimates stamped `age` s (or `age_ns`) before the clock.

        Simulated time: the clock moves on by `period` before each, and the
        controller handles each estimate before the next goes out.
        """
        for _ in range(count):
            back = int(round(age * 1e9)) if age_ns is None else int(age_ns)
            if self.sim:
                self.set_clock(self.now_ns + int(round(period * 1e9)))
                before = self.pipe.controller.estimates + self.pipe.controller.rejected
                self.pub.publish(joint_state(self.now_ns - back, self.names, z[:N], z[N:],
                                             frame_id=status))
                assert self.pipe.spin_until(
                    lambda: self.pipe.controller.estimates + self.pipe.controller.rejected
                    > before, 10)
            else:
                now = self.pipe.probe.get_clock().now().nanoseconds
                self.pub.publish(joint_state(now - back, self.names, z[:N], z[N:],
                                             frame_id=status))
                self.pipe.spin_until(lambda: False, period)

    def settle(self, seconds=0.3):
        """Let `seconds` pass (on the wall, and on the test's clock)."""
        if self.sim:
            self.set_clock(self.now_ns + int(round(seconds * 1e9)))
        self.pipe.spin_until(lambda: False, seconds)

    def status(self, name):
        """Return the controller's last diagnostic status `name` (level, message, values)."""
        self.diag.messages.clear()              # only what is published from now on
        self.pipe.controller.publish_diagnostics()
        want = f'controller_node: {name}'
        assert self.pipe.spin_until(lambda: any(s.name.endswith(want) for m in self.diag
                                                for s in m.status), 10)
        st = [s for m in self.diag for s in m.status if s.name.endswith(want)][-1]
        return st.level[0], st.message, {kv.key: kv.value for kv in st.values}


def _set(pipe, **values):
    node = pipe.controller.get_fully_qualified_name()
    client = pipe.probe.create_client(SetParameters, f'{node}/set_parameters')
    assert pipe.spin_until(client.service_is_ready, 10)
    fut = client.call_async(SetParameters.Request(parameters=[
        p.to_parameter_msg() for p in parameters(
            {k.replace('__', '.'): v for k, v in values.items()})]))
    assert pipe.spin_until(fut.done, 10)
    return fut.result().results[0]


def _lone(ros_context, namespace, **extra):
    """Return a lone controller on simulated time: the test's `Feed` drives its ``/clock``."""
    return Pipeline(ros_context, {**LONE, **extra}, namespace=namespace, sim_time=True,
                    nodes=('controller',))


def test_commands_are_minus_k_zbar_with_the_estimates_stamps(ros_context):
    with _lone(ros_context, 'ctl_law') as pipe:
        feed = Feed(pipe)
        feed.send(20)
        assert pipe.spin_until(lambda: len(feed.commands) >= 20 and len(feed.stamped) >= 20, 10)
        ctl = pipe.controller
        expected = np.clip(-ctl.gain @ Z, -ctl.limits, ctl.limits)
        assert np.abs(expected).max() > 1e-3        # a command that says something
        for u in feed.commands.messages:
            np.testing.assert_allclose(u, expected, rtol=1e-12, atol=1e-15)
        # one command per estimate, stamped with the estimate's stamp
        assert len(feed.commands) == 20 and ctl.commands == 20
        stamps = [m.header.stamp.sec * 10 ** 9 + m.header.stamp.nanosec
                  for m in feed.stamped.messages]
        assert len(set(stamps)) == 20 and all(m.header.frame_id == 'command'
                                              for m in feed.stamped.messages)
        assert list(feed.stamped[0].name) == ['body_force', 'piezo_1', 'piezo_2']
        level, message, values = feed.status('estimate')
        assert values['fresh'] == 'True' and message.startswith('last estimate'), message
        # fed every 4 ms or more, not at observer.rate: OK only if the spacing were h
        assert level == 1 and 'the design assumed 1 ms' in message, message


def test_disabled_publishes_zeros_once_then_nothing_and_resumes(ros_context):
    with _lone(ros_context, 'ctl_enabled') as pipe:
        feed = Feed(pipe)
        feed.send(10)
        assert pipe.spin_until(lambda: len(feed.commands) >= 10, 10)
        r = _set(pipe, controller__enabled=False)
        assert r.successful, r.reason
        feed.settle()
        before = len(feed.commands)
        feed.send(30)
        feed.settle()
        after = feed.commands.messages[before - 1:]
        # exactly one zero command (the one sent on switching off), then silence
        assert len(after) == 1 and not np.any(after[0]), after
        assert pipe.controller.zeros_sent == 1 and pipe.controller.commands == 10
        level, message, values = feed.status('rate')
        assert 'disabled' in message and values['commands'] == '10'
        r = _set(pipe, controller__enabled=True)
        assert r.successful, r.reason
        feed.send(10)
        assert pipe.spin_until(lambda: len(feed.commands) >= before + 10, 10)
        assert np.all(np.abs(feed.commands[-1]) > 0)


def test_the_enable_service_stops_with_zero_once_resumes_and_is_counted(ros_context):
    """``~/enable`` (std_srvs/SetBool, issue 23.8) sets controller.enabled."""
    from std_srvs.srv import SetBool
    with _lone(ros_context, 'ctl_enable_srv') as pipe:
        feed = Feed(pipe)
        ctl = pipe.controller
        client = pipe.probe.create_client(SetBool,
                                          f'{ctl.get_fully_qualified_name()}/enable')
        assert pipe.spin_until(client.service_is_ready, 10)

        def call(value):
            fut = client.call_async(SetBool.Request(data=value))
            assert pipe.spin_until(fut.done, 10)
            return fut.result()

        feed.send(5)
        assert pipe.spin_until(lambda: ctl.commands == 5, 10)
        r = call(False)
        assert r.success and r.message == 'controller.enabled: false', r.message
        assert ctl.get_parameter('controller.enabled').value is False
        feed.settle()
        feed.send(10)
        feed.settle()
        frames = [m.header.frame_id for m in feed.stamped]
        assert frames == ['command'] * 5 + ['zero: disabled'], frames
        level, message, values = feed.status('commands')
        assert values['disable_calls'] == '1' and values['enable_calls'] == '0', values
        r = call(True)
        assert r.success and ctl.get_parameter('controller.enabled').value is True
        feed.send(3)
        assert pipe.spin_until(lambda: ctl.commands == 8, 10)
        level, message, values = feed.status('commands')
        assert values['enable_calls'] == '1' and values['zeros_sent'] == '1', values


def test_clipped_commands_are_counted_and_reported(ros_context):
    with _lone(ros_context, 'ctl_clip', **{'controller.limits': [1e-6]}) as pipe:
        feed = Feed(pipe)
        feed.send(25)
        assert pipe.spin_until(lambda: len(feed.commands) >= 25, 10)
        u = np.array(feed.commands.messages)
        assert np.all(np.abs(u) <= 1e-6) and np.all(np.abs(u).max(axis=1) == 1e-6)
        assert pipe.controller.clipped == 25
        level, message, values = feed.status('commands')
        assert level == 1 and values['clipped'] == '25' and '25 clipped' in message, message
        # within the limits again (a run-time change): nothing more is clipped
        r = _set(pipe, controller__limits=[44.5, 0.34])
        assert r.successful, r.reason
        small = 1e-4 * Z                            # |K z| within every limit
        assert np.all(np.abs(pipe.controller.gain @ small) < [44.5, 0.34, 0.34])
        feed.send(5, z=small)
        assert pipe.spin_until(lambda: len(feed.commands) >= 30, 10)
        assert pipe.controller.clipped == 25
        np.testing.assert_allclose(feed.commands[-1], -pipe.controller.gain @ small)


def test_run_time_refusals_give_the_reason_and_keep_the_old_value(ros_context):
    with _lone(ros_context, 'ctl_refuse') as pipe:
        r = _set(pipe, controller__limits=[50.0, 0.34])
        assert not r.successful and 'controller.limits' in r.reason \
            and 'plant.input_limits' in r.reason, r.reason
        r = _set(pipe, controller__limits=[-1.0])
        assert not r.successful and 'controller.limits' in r.reason, r.reason
        r = _set(pipe, controller__estimate_timeout=100.0)
        assert not r.successful and 'controller.estimate_timeout' in r.reason, r.reason
        for name, value in (('controller__mode_weights', [1.0]), ('controller__check_modes', 50),
                            ('observer__gains', [1.0] * 5), ('plant__input_limits', [1.0])):
            r = _set(pipe, **{name: value})
            assert not r.successful, (name, r.reason)
        np.testing.assert_array_equal(pipe.controller.limits, [44.5, 0.34, 0.34])
        assert pipe.controller.settings['controller.estimate_timeout'] == 2.0


def test_stale_estimates_are_never_commanded(ros_context):
    with _lone(ros_context, 'ctl_stale') as pipe:
        feed = Feed(pipe)
        feed.send(10, age=5.0)                      # stamped 5 s ago: stale on arrival
        feed.send(10, status='open_loop')           # the observer's sensors are stale
        feed.send(10, status='held')
        feed.settle()
        assert len(feed.commands) == 0 and pipe.controller.commands == 0
        level, message, values = feed.status('estimate')
        assert level == 3 and values['fresh'] == 'False' and 'held' in message, message
        level, message, values = feed.status('rate')
        assert level == 3 and 'not commanding' in message, message


def test_estimate_stream_stopping_commands_zero_once_and_stale_status(ros_context):
    with _lone(ros_context, 'ctl_stop', **{'controller.estimate_timeout': 0.05}) as pipe:
        feed = Feed(pipe)
        feed.send(15, period=0.001)
        assert pipe.spin_until(lambda: len(feed.commands) >= 15, 10)
        assert np.any(feed.commands[-1])
        # nothing more: stale after controller.estimate_timeout (50 ms) of the clock
        feed.settle(0.1)
        assert pipe.spin_until(lambda: not pipe.controller.active and len(feed.stamped)
                               and feed.stamped[-1].header.frame_id == 'zero: stale', 5)
        n = len(feed.commands)
        feed.settle(WALL_STALE + 0.5)
        assert len(feed.commands) == n and not np.any(feed.commands[-1])
        # one zero after the last real command, then silence
        last = max(i for i, m in enumerate(feed.stamped.messages)
                   if m.header.frame_id == 'command')
        assert [m.header.frame_id for m in feed.stamped.messages[last + 1:]] == ['zero: stale']
        level, message, values = feed.status('estimate')
        assert level == 3 and 'old' in message, message
        # fresh again: commands again
        feed.send(5, period=0.001)
        assert pipe.spin_until(lambda: len(feed.commands) >= n + 1, 10)
        assert np.any(feed.commands[-1])


def test_bad_estimates_are_rejected_counted_and_the_node_keeps_running(ros_context):
    with _lone(ros_context, 'ctl_bad') as pipe:
        feed = Feed(pipe)
        bad = Z.copy()
        bad[0] = np.nan
        feed.send(3, z=bad)
        feed.pub.publish(joint_state(pipe.probe.get_clock().now().nanoseconds,
                                     ['x' * 10 ** 5], [1.0], [1.0], frame_id='corrected'))
        feed.settle()
        assert pipe.controller.rejected == 4 and len(feed.commands) == 0
        level, message, values = feed.status('estimate')
        assert len(values['last_rejected']) <= 200
        feed.send(5)
        assert pipe.spin_until(lambda: len(feed.commands) >= 5, 10)


def test_malformed_serialized_estimates_are_rejected_with_the_reason(ros_context):
    # The estimate is taken raw (serialized bytes): what a typed subscription
    # would never hand over (big-endian CDR, a truncated message, lengths
    # running past the end) is refused as ``malformed``, the node keeps running.
    with _lone(ros_context, 'ctl_raw') as pipe:
        feed = Feed(pipe)
        good = bytes(serialize_message(joint_state(feed.now_ns, feed.names, Z[:N], Z[N:],
                                                   frame_id='corrected')))
        big_endian = b'\x00\x00' + good[2:]
        truncated = good[:len(good) // 2]
        lying = bytearray(encode_joint_state(feed.now_ns, feed.names, Z[:N], Z[N:],
                                             frame_id='corrected'))
        vel_off, n_vel = parse_joint_state(bytes(lying)).arrays[1]
        end = vel_off + 8 * n_vel                                   # the effort count
        lying[end:end + 4] = (10 ** 9).to_bytes(4, 'little')
        for raw in (big_endian, truncated, bytes(lying)):
            before = pipe.controller.rejected
            feed.pub.publish(raw)
            assert pipe.spin_until(lambda: pipe.controller.rejected > before, 10)
            assert pipe.controller.last_reject.startswith('malformed'), \
                pipe.controller.last_reject
        assert len(feed.commands) == 0
        feed.send(5)
        assert pipe.spin_until(lambda: len(feed.commands) >= 5, 10)
        stamped = feed.stamped.messages[-1]
        assert stamped.header.frame_id == 'command'
        assert list(stamped.name) == pipe.controller.input_names
        np.testing.assert_array_equal(np.array(stamped.effort), feed.commands[-1])


def test_the_node_class_refuses_like_the_executable(ros_context):
    with pytest.raises(ParameterError, match=r'controller\.limits'):
        ControllerNode(context=ros_context, namespace='ctl_cls', parameter_overrides=parameters(
            {**LONE, 'controller.limits': [100.0]}))


def test_a_run_time_change_of_the_plants_limits_reaches_the_controller(ros_context):
    """plant_node lowers plant.input_limits: the controller clips to the smaller limits."""
    with Pipeline(ros_context, {**LONE, 'plant.input.kind': 'command'}, namespace='ctl_pe',
                  sim_time=False, nodes=('plant', 'controller')) as pipe:
        feed = Feed(pipe)
        node = pipe.plant.get_fully_qualified_name()
        client = pipe.probe.create_client(SetParameters, f'{node}/set_parameters')
        assert pipe.spin_until(client.service_is_ready, 10)
        fut = client.call_async(SetParameters.Request(parameters=[
            p.to_parameter_msg() for p in parameters({'plant.input_limits': [10.0, 0.1]})]))
        assert pipe.spin_until(fut.done, 10) and fut.result().results[0].successful
        ctl = pipe.controller
        assert pipe.spin_until(lambda: ctl.limits.tolist() == [10.0, 0.1, 0.1], 10), ctl.limits
        assert ctl.own_limits.tolist() == [44.5, 0.34, 0.34]
        # (wall clock here, stamped now: a command the loaded machine delays past
        # controller.max_delay is a zero instead; the commanded ones are what is checked.
        # A stamp far ahead of the clock is no longer fresh: issue 19.9)

        def commanded():
            return [np.array(m.effort) for m in feed.stamped if m.header.frame_id == 'command']
        for _ in range(100):
            feed.send(5, z=100 * Z)
            if pipe.spin_until(lambda: len(commanded()) >= 5, 1):
                break
        u = np.array(commanded())
        assert len(u) >= 5, len(feed.stamped)
        assert np.all(np.abs(u) <= [10.0, 0.1, 0.1]) and np.abs(u).max() == 10.0
        level, message, values = feed.status('commands')
        assert values['plant_limits'] == '[10.0, 0.1, 0.1]'


# -- once, in stamp order, not from the future (issue 19.9) --------------------------------
def test_an_older_or_future_estimate_is_not_commanded_and_is_counted(ros_context):
    """Older than the last one answered: not commanded; 1.9 s ahead (timeout 2 s): stale."""
    with _lone(ros_context, 'ctl_order') as pipe:
        feed = Feed(pipe)
        ctl = pipe.controller
        feed.send(3)
        assert pipe.spin_until(lambda: len(feed.stamped) >= 3, 10)
        last = ctl.last_stamp_ns
        # the clock moves on by 4 ms, the stamp is 8 ms back: older than the last answered
        feed.send(1, age=0.008)
        feed.settle(0.2)
        assert len(feed.stamped) == 3 and ctl.commands == 3 and ctl.out_of_order == 1
        assert ctl.last_stamp_ns == last
        # stamped 1.9 s ahead of the clock, within controller.estimate_timeout (2 s)
        feed.send(1, age=-1.9)
        feed.settle(0.2)
        assert ctl.future == 1 and ctl.commands == 3 and not ctl.active
        assert [m.header.frame_id for m in feed.stamped][3:] == ['zero: stale']
        level, message, values = feed.status('estimate')
        assert values['out_of_order'] == '1' and values['future'] == '1', values
        # the next timely estimate is commanded again
        feed.send(1)
        assert pipe.spin_until(lambda: ctl.commands == 4, 10) and ctl.active


# -- fail safe on delay: controller.max_delay ---------------------------------------------
def test_a_late_estimate_gets_zero_once_and_is_counted_a_timely_one_minus_k_zbar(ros_context):
    """
    ``d = floor((clock - stamp) / h) + 1`` periods; LONE's max_delay is 2.

    The test's clock stands still while the controller answers, so ``d`` is the
    stamp's age the test chose: 0 and 1.5 h are timely (d = 1, 2), 2 h (d = 3)
    and 5.5 h (d = 6) late.
    """
    with _lone(ros_context, 'ctl_late') as pipe:
        feed = Feed(pipe)
        ctl = pipe.controller
        assert ctl.max_delay == 2 and sorted(ctl.design.reports) == [1, 2]
        expected = np.clip(-ctl.gain @ Z, -ctl.limits, ctl.limits)
        feed.send(5)
        feed.send(1, age_ns=2 * H_NS - 1)           # d = 2: within the check, sent
        assert pipe.spin_until(lambda: len(feed.stamped) >= 6, 10)
        assert ctl.late == 0 and ctl.behind == 1 and ctl.commands == 6
        feed.send(1, age_ns=2 * H_NS)               # d = 3 > max_delay: zero once
        feed.send(3, age_ns=int(5.5 * H_NS))        # late again: nothing more
        feed.settle(0.01)
        assert pipe.spin_until(lambda: len(feed.stamped) >= 7, 10)
        feed.settle(0.2)
        assert ctl.late == 4 and ctl.commands == 6 and ctl.zeros_sent == 1
        assert len(feed.commands) == 7 and len(feed.stamped) == 7
        frames = [m.header.frame_id for m in feed.stamped.messages]
        assert frames == ['command'] * 6 + ['zero: late'], frames
        for u in feed.commands.messages[:6]:
            np.testing.assert_allclose(u, expected, rtol=1e-12, atol=1e-15)
        assert not np.any(feed.commands[6]) and not ctl.active
        level, message, values = feed.status('delay')
        # 4 of the period's 10 estimates late: ERROR (above 10 %)
        assert level == 2 and values['late'] == '4' and values['late_in_period'] == '4', message
        assert values['behind'] == '1' and values['max_delay'] == '2', values
        assert 'controller.max_delay = 2' in message and 'zero sent' in message, message
        # the next timely estimate: commanding again
        feed.send(1, age=0.0005)
        assert pipe.spin_until(lambda: len(feed.commands) >= 8 and len(feed.stamped) >= 8, 10)
        np.testing.assert_allclose(feed.commands[-1], expected, rtol=1e-12, atol=1e-15)
        assert ctl.active and feed.stamped[-1].header.frame_id == 'command'
        # one late in 20: WARN
        feed.send(18)
        feed.send(1, age_ns=3 * H_NS)
        level, message, values = feed.status('delay')
        assert level == 1 and values['late_in_period'] == '1' and values['late'] == '5', message
        feed.send(5)
        level, message, values = feed.status('delay')
        assert level == 0 and values['late_in_period'] == '0', message


def test_max_delay_changes_at_run_time_only_to_delays_the_check_predicts_stable(ros_context):
    with _lone(ros_context, 'ctl_maxd') as pipe:
        feed = Feed(pipe)
        ctl = pipe.controller
        # LONE's design grows at delay 3 (+12 1/s): refused, with the reason
        r = _set(pipe, controller__max_delay=3)
        assert not r.successful and 'controller.max_delay' in r.reason \
            and 'at most 2' in r.reason and 'destabilised' in r.reason, r.reason
        assert ctl.max_delay == 2
        r = _set(pipe, controller__max_delay=1)
        assert r.successful, r.reason
        assert ctl.max_delay == 1
        feed.send(1, age_ns=int(1.5 * H_NS))        # d = 2 > 1: late now
        assert pipe.spin_until(lambda: ctl.late == 1, 10)
        assert ctl.commands == 0
        r = _set(pipe, controller__max_delay=2)     # back up: checked already, stable
        assert r.successful, r.reason
        feed.send(1, age_ns=int(1.5 * H_NS))
        assert pipe.spin_until(lambda: ctl.commands == 1, 10) and ctl.late == 1


def test_a_delay_up_to_max_delay_predicted_unstable_is_refused_at_start(ros_environment,
                                                                        tmp_path):
    """Refuse max_delay 3: the LONE design is stable at delays 1 and 2, unstable at 3."""
    args = [arg for key, value in (('modes', '6'), ('controller.check_modes', '6'),
                                   ('controller.mode_weights', '[1000.0]'),
                                   ('controller.input_weights', '[1.0, 100.0]'),
                                   ('controller.max_delay', '3'))
            for arg in ('-p', f'{key}:={value}')]
    line = _one_line_exit_2(args, 'controller.max_delay', tmp_path,
                            ('at most 2', '3 periods after its output', 'spectral abscissa'))
    assert float(line.split('spectral abscissa ')[1].split(' ')[0]) > 1.0, line
    with pytest.raises(ParameterError, match=r'controller\.max_delay = 3: .*at most 2'):
        from beam_observer.core.command_policy import ControllerDesign
        ControllerDesign.from_settings(Settings({**LONE, 'controller.max_delay': 3},
                                                node='controller'))
    design = ControllerDesign.from_settings(Settings(LONE, node='controller'))
    assert sorted(design.delay_abscissas) == [1, 2]
    assert all(a < 0 for a in design.delay_abscissas.values())


def test_the_default_max_delay_is_the_longest_delay_the_default_design_survives():
    """Default design, 100 check modes, zeta 0.002: stable at delays 1 .. 3, not at 4."""
    from beam_observer.config.settings import param
    from beam_observer.core.command_policy import ControllerDesign
    assert param('controller.max_delay').default == 3
    st = Settings({'observer.publish': 'sample', 'beam.damping_ratio': 0.002},
                  node='controller')
    design = ControllerDesign.from_settings(st)     # checks 1 .. 3: stable
    assert sorted(design.delay_abscissas) == [1, 2, 3]
    assert max(design.delay_abscissas.values()) < -0.5
    with pytest.raises(ParameterError, match=r'controller\.max_delay = 4: .*at most 3'):
        design.check_delays(4)


def test_the_shipped_config_starts_the_controller(ros_environment, tmp_path):
    """
    ``ros2 run beam_observer controller_node --ros-args --params-file config/beam.yaml``.

    Issue 23.5: it exited 2 ("observer.publish = 'timer': expected sample", then the
    lossless beam's spillover check).  The file's ``/**/controller_node`` block gives it
    the observer's per-sample publishing and the damping its check assumes: it starts,
    logs its design, runs and stops cleanly.
    """
    out = _started_controller(['--params-file', CONFIG], tmp_path / 'shipped.log')
    assert 'u = -K zbar on 16 observer modes' in out and '0 destabilised' in out, out


def _started_controller(ros_args, log_path):
    """Start controller_node with `ros_args`, wait for its design, stop it (exit 0); its log."""
    import time
    p = NodeProcess(node_executable('controller_node'), ros_args, log_path=str(log_path))
    try:
        deadline = time.monotonic() + 120
        while ('u = -K zbar on' not in p.output() and p.proc.poll() is None
               and time.monotonic() < deadline):
            time.sleep(0.2)
        assert p.proc.poll() is None, p.output()
        out = p.output()
    finally:
        code = p.stop()
    assert code == 0, p.output()
    return out


def test_a_calibrated_file_gives_the_controller_its_model_damping(ros_environment, tmp_path):
    """
    ``--params-file config/beam.yaml --params-file calibrated.yaml`` (issue 21.2).

    The controller designs and checks on the model's ``beam.damping_ratio`` (not the
    plant's).  The file `identify` writes repeats it in a ``/**/controller_node``
    block: rcl applies config/beam.yaml's own block of the controller after every
    ``/**``, so a ``/**`` alone would leave the controller at 0.002.
    """
    import types
    from beam_observer.studies.identify.report import parameter_file_text
    result = types.SimpleNamespace(
        values=lambda: {'beam.body_mass': 0.5, 'beam.damping_ratio': 0.0031}, dt=1e-3,
        n_samples=100, every=1, modes=20, nfev=3, seconds=1.0, residual_rms=1e-5,
        residual_rms_start=1.0, names=['beam.body_mass', 'beam.damping_ratio'],
        start=[0.5, 1e-3], value=[0.5, 0.0031], stderr=[1e-6, 1e-6], identified=[True, True],
        unidentified=[], warnings=[])
    record = types.SimpleNamespace(source='test', t=np.zeros(100), duration=0.1,
                                   input_names=['body_force'], output_names=['y'])
    calibrated = tmp_path / 'calibrated.yaml'
    calibrated.write_text(parameter_file_text(result, record))
    out = _started_controller(['--params-file', CONFIG, '--params-file', str(calibrated)],
                              tmp_path / 'calibrated.log')
    import re
    said = re.findall(r'zeta = ([0-9.e+-]+)', out)
    assert said and set(said) == {'0.0031'}, (said, out)
