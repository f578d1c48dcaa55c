"""
``composed_node`` (issue 22.3): the nodes in one process, the estimate handed over in process.

In process through the harness (`Pipeline(..., composed=True)`, what
``composed_node`` does: `beam_observer.ros.composed.connect`), the
parameter blocks through `composed.build` in a context with a params file, and
the installed executable as a process: its exit on a bad command line, its
stop on SIGINT, and the estimate still on the topic for a subscriber outside.
"""

import os
import signal
import time

from beam_observer.ros import composed
from beam_observer.ros.messages import stamp_to_ns
from beam_observer.ros.params import sample_qos
from beam_observer.testing import node_executable, Pipeline, Process, spin_until
import pytest
import rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), '..', '..'))
CONFIG = os.path.join(ROOT, 'config', 'beam.yaml')
# a small damped loop that the controller's spillover check passes quickly
SMALL = {'modes': 4, 'plant.modes': 4, 'plant.damping_ratio': 0.002,
         'beam.damping_ratio': 0.002, 'controller.check_modes': 4, 'plant.input.kind': 'command',
         'observer.publish': 'sample'}
RELIABLE = QoSProfile(depth=10000, reliability=ReliabilityPolicy.RELIABLE)


def _stamped(msg):
    return stamp_to_ns(msg.header.stamp), msg.header.frame_id


def test_parse_names_orders_and_refuses_in_one_line():
    assert composed.parse_names(['controller_node', 'plant', 'observer', '--ros-args',
                                 'monitor']) == ['observer', 'controller', 'plant']
    for argv, said in ((['observer', 'bogus\nnode'], "unknown node 'bogus\\\\nnode'"),
                       (['observer', 'observer_node'], "node 'observer' given twice"),
                       (['--ros-args', '-p', 'a:=1'], 'usage: composed_node')):
        with pytest.raises(composed.UsageError) as err:
            composed.parse_names(argv)
        assert said in str(err.value) and '\n' not in str(err.value), str(err.value)


def test_composed_controller_answers_each_estimate_once_in_process(ros_context):
    """
    The observer calls the controller with the bytes it publishes; no DDS take of its own.

    Every command answers an estimate the observer produced, once (no stamp twice,
    nothing refused as out of order, as a second copy from DDS would be); the
    estimate is still published: a subscriber of the topic (the harness's probe,
    over DDS) receives the estimates the controller answered.
    """
    with Pipeline(ros_context, SMALL, namespace='composed_loop',
                  nodes=('plant', 'observer', 'controller'),
                  plant={'plant.real_time_factor': 0.5}, composed=True) as pipe:
        ctl = pipe.controller
        topic = pipe.observer.pub_estimate.topic_name
        assert not [s for s in ctl.subscriptions if s.topic_name == topic]
        assert [c.__wrapped__ for c in pipe.observer.consumers['estimate']] == [
            ctl.on_estimate]
        estimates = pipe.record('estimate', JointState, RELIABLE, _stamped)
        commands = pipe.record('commands_stamped', JointState, RELIABLE, _stamped)
        assert pipe.spin_until(lambda: len(commands) > 300 and len(estimates) > 300, 120), \
            (len(commands), len(estimates))
        answered = [s for s, what in commands.messages if what == 'command']
        seen = {s for s, status in estimates.messages}
        policy = ctl.policy
        out_of_order, n_estimates = policy.out_of_order, policy.estimates
    assert len(answered) == len(set(answered)) > 200, len(answered)
    assert answered == sorted(answered)
    assert out_of_order == 0, out_of_order
    # the probe subscribed after the start: the commands answer what it then received
    late = [s for s in answered if s > min(seen)]
    missing = [s for s in late if s not in seen]
    assert len(late) > 200 and not missing, missing[:5]
    # each estimate the controller saw is one the observer produced, once
    assert n_estimates >= len(answered)


def test_composed_loop_takes_no_sample_and_no_command_over_dds(ros_context):
    """
    Plant -> observer (inputs, outputs) and controller -> plant (commands) in process too.

    The observer has no ``outputs``/``inputs`` subscription and the plant none on
    ``commands``; every command the controller sends is applied by the plant from the
    very next sample (one period: the command answering y_k is in before the plant
    steps past t_k+1), and a probe on ``outputs`` and ``inputs`` still gets them over
    DDS, as one on ``estimate`` does.
    """
    # a command times out after one period: in process, each one holds until the next
    # (it first applies at t_k+1 wherever it arrives from: review of e095c27)
    with Pipeline(ros_context, SMALL, namespace='composed_all',
                  nodes=('plant', 'observer', 'controller'),
                  plant={'plant.real_time_factor': 0.5, 'plant.command_timeout': 0.001},
                  composed=True) as pipe:
        assert pipe.connected == ['inputs', 'outputs', 'estimate', 'commands']
        assert pipe.plant.sub_commands is None              # destroyed, not left dangling
        taken = {s.topic_name for node in pipe.nodes.values() for s in node.subscriptions}
        for node, topic in ((pipe.observer, 'outputs'), (pipe.observer, 'inputs'),
                            (pipe.plant, 'commands'), (pipe.controller, 'estimate')):
            assert node.resolve_topic_name(topic) not in taken, topic
        h_ns = pipe.plant.dt_ns
        commands = pipe.record('commands_stamped', JointState, RELIABLE,
                               lambda m: (stamp_to_ns(m.header.stamp), m.header.frame_id,
                                          tuple(m.effort)))
        inputs = pipe.record('inputs', JointState, RELIABLE,
                             lambda m: (stamp_to_ns(m.header.stamp), tuple(m.effort)))
        outputs = pipe.record('outputs', JointState, sample_qos(pipe.plant.settings),
                              _stamped)
        estimates = pipe.record('estimate', JointState, RELIABLE, _stamped)
        assert pipe.spin_until(lambda: len(commands) > 400 and len(inputs) > 400, 120), \
            (len(commands), len(inputs))
        pipe.spin_until(lambda: False, 0.3)
        timed_out = pipe.plant.timed_out_commands
    assert timed_out == 0, timed_out
    applied = dict(inputs.messages)
    answered = [(s, u) for s, what, u in commands.messages if what == 'command']
    checked = [(s, u) for s, u in answered if s + h_ns in applied]
    assert len(checked) > 300, len(checked)
    late = [(s, u, applied[s + h_ns]) for s, u in checked if applied[s + h_ns] != u]
    shift = {d: sum(applied.get(s + d * h_ns) == u for s, u in checked) for d in range(4)}
    assert not late, (len(late), len(checked), shift)     # each acts from the next sample
    assert len(outputs) > 300 and len(estimates) > 300


def test_composed_plant_restart_resets_the_observer_before_its_first_sample(ros_context):
    """
    The plant cleaned up, configured and activated again: simulated time starts at 0.

    The observer follows the plant's time in process (`connect_clock`): it resets at
    the plant's first sample of the new run, refuses none of its samples as old or
    late (its own clock, one take behind, still read the old time), resets once, and
    its estimates start again at stamp 0.
    """
    with Pipeline(ros_context, SMALL, namespace='composed_restart',
                  nodes=('plant', 'observer'), plant={'plant.real_time_factor': 0.5},
                  composed=True) as pipe:
        estimates = pipe.record('estimate', JointState, RELIABLE, _stamped)
        assert pipe.spin_until(lambda: len(estimates) > 100, 60), len(estimates)
        for label in ('deactivate', 'cleanup', 'configure', 'activate'):
            assert pipe.transition(label, ['plant']) == {'plant': True}, label
        before = len(estimates)
        assert pipe.spin_until(lambda: len(estimates) > before + 100, 60)
        rejected = dict(pipe.observer.rejected)
        resets = pipe.observer.reset_count
    stamps = [s for s, _ in estimates.messages[before:]]
    assert not rejected, rejected
    assert resets == 1, resets
    assert min(stamps) == 0 and stamps == sorted(stamps), stamps[:5]


def test_composed_plant_waits_for_its_in_process_observer_to_be_active(ros_context):
    """
    ``plant.wait_for_subscribers``: an observer handed the samples counts once active.

    Managed nodes (``autostart: False``) activated plant first: the plant waits (the
    observer is configured but inactive, it would drop the first samples), then starts
    when the observer is activated, and the observer's first estimate is the sample at 0.
    """
    with Pipeline(ros_context, {**SMALL, 'autostart': False}, namespace='composed_wait',
                  nodes=('plant', 'observer'),
                  plant={'plant.real_time_factor': 0.5, 'plant.wait_for_subscribers': 1,
                         'plant.wait_timeout': 60.0}, composed=True) as pipe:
        assert all(pipe.transition('configure').values())
        true_state = pipe.record('true_state', JointState, sample_qos(pipe.plant.settings),
                                 _stamped)
        estimates = pipe.record('estimate', JointState, RELIABLE, _stamped)
        assert pipe.transition('activate', ['plant']) == {'plant': True}
        pipe.spin_until(lambda: False, 1.5)
        assert pipe.plant.step_index == 0 and not true_state.messages
        assert pipe.transition('activate', ['observer']) == {'observer': True}
        # well before plant.wait_timeout (60 s): started by the active observer
        assert pipe.spin_until(lambda: len(estimates) > 50, 20), len(estimates)
    assert estimates.messages[0][0] == 0, estimates.messages[:3]


def test_parameter_blocks_apply_per_node_as_when_run_alone(ros_context, tmp_path):
    """A params file's ``/**`` block for all, ``/**/<node>`` for one: rcl's rules, per node."""
    path = tmp_path / 'blocks.yaml'
    path.write_text('/**:\n  ros__parameters:\n    modes: 4\n    plant.modes: 4\n'
                    '    plant.damping_ratio: 0.002\n    beam.damping_ratio: 0.002\n'
                    '    controller.check_modes: 4\n'
                    '/**/observer_node:\n  ros__parameters:\n    observer.rate: 500.0\n'
                    '/**/controller_node:\n  ros__parameters:\n'
                    '    controller.estimate_timeout: 0.125\n')
    context = rclpy.Context()
    context.init(args=['composed_node', '--ros-args', '-r', '__ns:=/blocks',
                       '--params-file', CONFIG, '--params-file', str(path)],
                 domain_id=int(os.environ.get('ROS_DOMAIN_ID', '0') or 0))
    nodes = []
    try:
        built = composed.build(['observer', 'controller'], nodes, context=context,
                               connect=lambda *a: None)
        obs, ctl = built['observer'], built['controller']
        assert [n.get_fully_qualified_name() for n in nodes] == ['/blocks/observer_node',
                                                                 '/blocks/controller_node']
        assert obs.settings['modes'] == ctl.settings['modes'] == 4
        assert obs.settings['observer.rate'] == 500.0
        assert ctl.settings['observer.rate'] == 1000.0        # the file's, not the observer's
        assert ctl.settings['controller.estimate_timeout'] == 0.125
        # not connected (connect replaced): the controller keeps its own subscription
        assert [s for s in ctl.subscriptions if s.topic_name == '/blocks/estimate']
    finally:
        for node in nodes:
            node.destroy_node()
        context.try_shutdown()


def _run(argv, env=None):
    p = Process(argv, env)
    code = p.wait(120)
    return code, p.output()


def test_executable_refuses_a_bad_command_line_with_status_2_and_one_line():
    exe = node_executable('composed_node')
    for argv, said in (([exe, 'observer', 'plantt', '--ros-args'], "unknown node 'plantt'"),
                       ([exe, 'observer', '--ros-args', '--params-file', CONFIG, '-p',
                         'observer.method:=euler'], 'observer.method')):
        code, out = _run(argv)
        lines = [line for line in out.strip().splitlines() if line.strip()
                 and not line.startswith('[INFO]')]
        assert code == 2 and len(lines) == 1 and said in lines[0], out
        assert 'Traceback' not in out and lines[0].startswith('composed_node: error:'), out


def test_executable_runs_the_loop_publishes_the_estimate_and_stops_on_sigint(
        ros_environment, tmp_path):
    """
    ``composed_node plant observer controller``: commands answer the estimates; SIGINT: exit 0.

    The estimate reaches this process's subscriber (outside the composed process),
    and each command answers one of them, once.  The process exits within 2 s of SIGINT.
    """
    exe = node_executable('composed_node')
    params = [arg for k, v in SMALL.items() for arg in ('-p', f'{k}:={v}')]
    argv = [exe, 'plant', 'observer', 'controller', '--ros-args', '-r', '__ns:=/composed',
            '--params-file', CONFIG, *params, '-p', 'plant.wait_for_subscribers:=0',
            '-p', 'use_sim_time:=true', '-p', 'plant.publish_clock:=true',
            '-p', 'plant.real_time_factor:=0.5']
    context = rclpy.Context()
    context.init(domain_id=ros_environment)
    node = rclpy.create_node('composed_probe', namespace='/composed', context=context)
    from rclpy.executors import SingleThreadedExecutor
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    estimates, commands = [], []
    node.create_subscription(JointState, 'estimate', lambda m: estimates.append(_stamped(m)),
                             RELIABLE)
    node.create_subscription(JointState, 'commands_stamped',
                             lambda m: commands.append(_stamped(m)), RELIABLE)
    proc = Process(argv, log_path=str(tmp_path / 'composed.log'))
    try:
        got = spin_until(executor, lambda: len(commands) > 300 and len(estimates) > 300, 120)
        assert got, proc.output()[-3000:]
        assert proc.proc.poll() is None, proc.output()[-3000:]
        proc.proc.send_signal(signal.SIGINT)
        t0 = time.monotonic()
        code = proc.wait(10)
        took = time.monotonic() - t0
        spin_until(executor, lambda: False, 0.5)       # what was still in flight
    finally:
        if proc.proc.poll() is None:
            proc.kill()
        node.destroy_node()
        executor.shutdown()
        context.try_shutdown()
    out = proc.output()
    assert code == 0 and took < 2.0, (code, took, out[-2000:])
    assert 'taken directly, not over DDS' in out, out[-2000:]
    answered = [s for s, what in commands if what == 'command']
    seen = {s for s, _ in estimates}
    assert len(answered) == len(set(answered)) > 200
    late = [s for s in answered if s > min(seen)]
    unseen = [s for s in late if s not in seen]
    # The command leaves before its estimate is published (observer_node: consumers
    # first), so a stop between the two leaves the last answered estimate unpublished
    # (seen once in CI: the last of 300, 1.695 s); every other one was published.
    if unseen == [max(answered)] and max(answered) > max(seen):
        unseen = []
    assert late and not unseen, unseen[:5]
