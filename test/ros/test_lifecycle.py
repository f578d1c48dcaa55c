"""
Managed nodes (issue 23.7): the lifecycle services drive the nodes.

A client node calls ``lifecycle_msgs/srv/ChangeState`` and ``GetState`` on
``<node>/change_state`` and ``<node>/get_state`` (what ``ros2 lifecycle
set`` and ``ros2 lifecycle get`` call) and watches what the nodes publish;
the nodes run in the harness's `Pipeline` on simulated time (the plant is
the sensor source and the monitor measures the observer's error against
the plant's true state), or as executables for what only a process shows
(its log, its exit).
"""

import time

from beam_observer.testing import node_executable, NodeProcess, Pipeline, Process, spin_until
from diagnostic_msgs.msg import DiagnosticArray
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetState
import numpy as np
import pytest
from rcl_interfaces.srv import ListParameters
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import qos_profile_sensor_data, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64

RELIABLE = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
FAST = {'plant.real_time_factor': 20.0}
MATCHED = {'modes': 16, 'plant.modes': 16, 'observer.method': 'sampled'}
# a loop the controller's spillover check accepts (test_composed.SMALL)
LOOP = {'modes': 4, 'plant.modes': 4, 'plant.damping_ratio': 0.002, 'beam.damping_ratio': 0.002,
        'controller.check_modes': 4,
        'observer.publish': 'sample'}


class Lifecycle:
    """A client of one node's lifecycle services (as ``ros2 lifecycle`` is)."""

    def __init__(self, client_node, node_name, spin):
        self.spin = spin
        self.change = client_node.create_client(ChangeState, f'{node_name}/change_state')
        self.get = client_node.create_client(GetState, f'{node_name}/get_state')
        self.params = client_node.create_client(ListParameters, f'{node_name}/list_parameters')

    def _call(self, client, request, timeout=30.0):
        assert self.spin(client.service_is_ready, timeout), f'{client.srv_name} not offered'
        future = client.call_async(request)
        assert self.spin(future.done, timeout), f'{client.srv_name}: no answer'
        return future.result()

    def state(self):
        """Return the node's state label (``unconfigured``, ``inactive``, ...)."""
        return self._call(self.get, GetState.Request()).current_state.label

    def set(self, label):  # noqa: A003 (as `ros2 lifecycle set`)
        """Request the transition `label` (``configure``, ...); return its success."""
        return self._call(self.change, ChangeState.Request(
            transition=Transition(label=label))).success

    def parameter_names(self):
        """Return the names the node lists (``ros2 param list``)."""
        return set(self._call(self.params, ListParameters.Request()).result.names)


def _stamp(msg):
    return msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec


def test_observer_driven_through_its_lifecycle(ros_context):
    """Unconfigured and silent, configured and silent, active and converging, twice; cleanup."""
    with Pipeline(ros_context, MATCHED, plant=FAST, observer={'autostart': False}) as pipe:
        estimates = pipe.record('estimate', JointState, RELIABLE,
                                transform=lambda m: (_stamp(m), time.monotonic()))
        errors = pipe.record('error_norm_sq', Float64, RELIABLE,
                             transform=lambda m: (m.data, time.monotonic()))
        diag = pipe.record('/diagnostics', DiagnosticArray, 100,
                           transform=lambda m: [(s.name, s.level[0], s.message)
                                                for s in m.status])
        obs = Lifecycle(pipe.probe, '/beam/observer_node', pipe.spin_until)
        # autostart:=false: waits unconfigured, declares only what it needs to start
        assert obs.state() == 'unconfigured'
        assert 'observer.gains' not in obs.parameter_names()
        assert pipe.spin_until(lambda: pipe.plant.step_index > 500, 60)   # the plant runs
        assert len(estimates) == 0 and len(errors) == 0

        assert obs.set('configure')
        assert obs.state() == 'inactive'
        names = obs.parameter_names()
        assert {'observer.gains', 'observer.rate', 'modes', 'autostart'} <= names
        steps = pipe.plant.step_index
        assert pipe.spin_until(lambda: pipe.plant.step_index > steps + 500, 60)
        assert len(estimates) == 0                     # inactive: nothing published
        assert any(name.endswith('observer_node: lifecycle') and 'inactive' in message
                   for status in diag.messages for name, _, message in status)

        def converge(since):
            """Spin until ||e||^2 published after `since` fell 4 decades; those values."""
            def fell():
                e = [v for v, w in errors.messages if w >= since]
                return len(e) > 50 and min(e) < 1e-4 * e[0]
            assert pipe.spin_until(fell, 120), 'no convergence'
            return [v for v, w in errors.messages if w >= since]

        assert obs.set('activate')
        assert obs.state() == 'active'
        first = converge(0.0)

        assert obs.set('deactivate')
        assert obs.state() == 'inactive'
        pipe.spin_until(lambda: False, 0.3)           # the ones already on the wire
        n, stopped = len(estimates), time.monotonic()
        est = pipe.observer.estimator
        taken = (est.processed, est.pending, sum(pipe.observer.rejected.values()))
        steps = pipe.plant.step_index
        assert pipe.spin_until(lambda: pipe.plant.step_index > steps + 500, 60)
        assert len(estimates) == n, 'estimates published while inactive'
        # the samples of the pause were dropped: none folded in, queued or refused
        assert (est.processed, est.pending, sum(pipe.observer.rejected.values())) == taken
        assert pipe.observer.estimator is not None      # the model is kept

        assert obs.set('activate')
        resumed = time.monotonic()
        again = converge(resumed)
        # it started again from the initial guess (the pause's samples not used): its
        # error rose back towards the size of the first run's start, then fell again
        assert pipe.observer.estimator.restarts == 1
        assert max(again) > 1e2 * first[-1], (max(again), first[-1])
        assert [w for _, w in estimates.messages if stopped < w < resumed - 0.05] == []

        assert obs.set('deactivate') and obs.set('cleanup')
        assert obs.state() == 'unconfigured'
        assert pipe.observer.estimator is None          # the model released
        # and it can be configured again (the parameters kept their values)
        assert obs.set('configure') and obs.state() == 'inactive'


def test_a_bad_parameter_fails_configure_with_the_reason(ros_context, tmp_path):
    """autostart:=false and observer.rate:=-5: configure answers FAILURE, the log says why."""
    proc = NodeProcess(node_executable('observer_node'),
                       ['-r', '__ns:=/lc_bad', '-p', 'autostart:=false',
                        '-p', 'observer.rate:=-5.0'],
                       log_path=str(tmp_path / 'observer.log'))
    client = rclpy.create_node('lifecycle_client', context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(client)
    diag = []
    client.create_subscription(DiagnosticArray, '/diagnostics',
                               lambda m: diag.extend((s.name, s.level[0], s.message)
                                                     for s in m.status), 100)
    try:
        obs = Lifecycle(client, '/lc_bad/observer_node',
                        lambda p, t: spin_until(executor, p, t))
        assert obs.state() == 'unconfigured'          # autostart:=false: started, waiting
        assert not obs.set('configure')
        assert obs.state() == 'unconfigured'
        assert spin_until(executor, lambda: any(
            name == '/lc_bad/observer_node: lifecycle' and level == 2 and 'observer.rate' in m
            for name, level, m in diag), 10)
        # the node keeps running and says why, in one line
        assert proc.proc.poll() is None
        lines = [ln for ln in proc.output().splitlines() if 'configure failed' in ln]
        assert len(lines) == 1 and 'observer.rate' in lines[0] and '-5' in lines[0], lines
    finally:
        assert proc.stop() == 0
        client.destroy_node()
        executor.shutdown()


def test_autostart_false_plant_is_silent_until_activated(ros_context):
    """A plant waiting unconfigured, or inactive, publishes nothing, /clock included."""
    with Pipeline(ros_context, MATCHED, plant={**FAST, 'autostart': False},
                  nodes=('plant',)) as pipe:
        clock = pipe.record('/clock', Clock, 100)
        outputs = pipe.record('outputs', JointState, qos_profile_sensor_data)
        plant = Lifecycle(pipe.probe, '/beam/plant_node', pipe.spin_until)
        assert plant.state() == 'unconfigured'
        pipe.spin_until(lambda: False, 1.0)
        assert len(clock) == 0 and len(outputs) == 0
        assert plant.set('configure') and plant.state() == 'inactive'
        pipe.spin_until(lambda: False, 1.0)
        assert len(clock) == 0 and len(outputs) == 0
        assert plant.set('activate')
        assert pipe.spin_until(lambda: len(clock) > 100 and len(outputs) > 100, 60)
        assert plant.set('deactivate')
        pipe.spin_until(lambda: False, 0.3)
        n_clock, n_out = len(clock), len(outputs)
        pipe.spin_until(lambda: False, 1.0)
        assert (len(clock), len(outputs)) == (n_clock, n_out), 'published while inactive'


def test_autostart_false_monitor_is_silent_until_activated(ros_context):
    """The observer's estimates flow; the monitor publishes nothing until configured, active."""
    with Pipeline(ros_context, MATCHED, plant=FAST, monitor={'autostart': False}) as pipe:
        estimates = pipe.record('estimate', JointState, RELIABLE)
        errors = pipe.record('error_norm_sq', Float64, RELIABLE)
        mon = Lifecycle(pipe.probe, '/beam/monitor_node', pipe.spin_until)
        assert mon.state() == 'unconfigured'
        assert pipe.spin_until(lambda: len(estimates) > 200, 60)
        assert len(errors) == 0
        assert mon.set('configure') and mon.state() == 'inactive'
        n = len(estimates)
        assert pipe.spin_until(lambda: len(estimates) > n + 200, 60)
        assert len(errors) == 0 and pipe.monitor.matches == 0     # inactive: nothing matched
        assert mon.set('activate') and mon.state() == 'active'
        assert pipe.spin_until(lambda: len(errors) > 100, 60)


def test_autostart_false_controller_is_silent_until_activated(ros_context):
    """No command before the controller is configured and active; none after deactivate."""
    with Pipeline(ros_context, LOOP, plant=FAST, nodes=('plant', 'observer', 'controller'),
                  controller={'autostart': False}) as pipe:
        estimates = pipe.record('estimate', JointState, RELIABLE)
        commands = pipe.record('commands_stamped', JointState, RELIABLE,
                               transform=lambda m: (time.monotonic(), m.header.frame_id))
        ctl = Lifecycle(pipe.probe, '/beam/controller_node', pipe.spin_until)
        assert ctl.state() == 'unconfigured'
        assert pipe.spin_until(lambda: len(estimates) > 200, 60)
        assert len(commands) == 0
        assert ctl.set('configure') and ctl.state() == 'inactive'
        n = len(estimates)
        assert pipe.spin_until(lambda: len(estimates) > n + 200, 60)
        assert len(commands) == 0
        assert ctl.set('activate')
        assert pipe.spin_until(lambda: len(commands) > 100, 60)
        assert ctl.set('deactivate')
        pipe.spin_until(lambda: False, 0.3)
        n, stopped = len(estimates), time.monotonic()
        assert pipe.spin_until(lambda: len(estimates) > n + 200, 60)
        assert [w for w, _ in commands.messages if w > stopped] == []
        # the plant holds the last command it received: deactivating commanded zero first
        # (review: the beam stayed pushed by the last u = -K zbar)
        assert commands.messages[-1][1] == 'zero: inactive', commands.messages[-3:]
        assert pipe.plant.command is not None and not np.any(pipe.plant.command)
        # active again, then shut down from active: zero again
        assert ctl.set('activate')
        n = len(commands)
        assert pipe.spin_until(lambda: len(commands) > n + 100, 60)
        assert np.any(pipe.plant.command)
        assert ctl.set('shutdown') and ctl.state() == 'finalized'
        assert pipe.spin_until(lambda: not np.any(pipe.plant.command), 10)
        assert commands.messages[-1][1] == 'zero: inactive', commands.messages[-3:]


def test_an_inactive_controller_still_follows_the_plants_limits(ros_context):
    """plant.input_limits lowered while the controller is inactive: it clips to them after."""
    from beam_observer.testing import parameters
    from rcl_interfaces.srv import SetParameters
    with Pipeline(ros_context, LOOP, plant=FAST, nodes=('plant', 'controller'),
                  namespace='lc_limits') as pipe:
        ctl = pipe.controller
        assert pipe.transition('deactivate', ['controller']) == {'controller': True}
        node = pipe.plant.get_fully_qualified_name()
        client = pipe.probe.create_client(SetParameters, f'{node}/set_parameters')
        assert pipe.spin_until(client.service_is_ready, 10)
        fut = client.call_async(SetParameters.Request(parameters=[
            p.to_parameter_msg() for p in parameters({'plant.input_limits': [10.0, 0.1]})]))
        assert pipe.spin_until(fut.done, 10) and fut.result().results[0].successful
        # (review: the gated /parameter_events left the old limits in force after activate)
        assert pipe.spin_until(lambda: ctl.limits.tolist() == [10.0, 0.1, 0.1], 10), ctl.limits
        assert pipe.transition('activate', ['controller']) == {'controller': True}
        assert ctl.limits.tolist() == [10.0, 0.1, 0.1]


def test_composed_pipeline_follows_the_transitions(ros_context):
    """As composed_node runs them, all waiting: the harness drives them together, then one."""
    nodes = ('plant', 'observer', 'controller', 'monitor')
    with Pipeline(ros_context, {**LOOP, 'autostart': False}, plant=FAST, nodes=nodes,
                  composed=True) as pipe:
        assert pipe.states() == dict.fromkeys(nodes, 'unconfigured')
        commands = pipe.record('commands_stamped', JointState, RELIABLE,
                               transform=lambda m: time.monotonic())
        errors = pipe.record('error_norm_sq', Float64, RELIABLE)
        pipe.spin_until(lambda: False, 1.0)
        assert len(commands) == 0 and len(errors) == 0
        assert getattr(pipe.plant, 'step_index', 0) == 0      # nothing built, nothing run
        assert pipe.transition('configure') == dict.fromkeys(
            ('monitor', 'controller', 'observer', 'plant'), True)
        assert pipe.states() == dict.fromkeys(nodes, 'inactive')
        # the estimate goes to the controller in process, even though it was configured late
        topic = pipe.observer.pub_estimate.topic_name
        assert not [s for s in pipe.controller.subscriptions if s.topic_name == topic]
        assert all(pipe.transition('activate').values())
        assert pipe.spin_until(lambda: len(commands) > 100 and len(errors) > 100, 60)
        # the controller alone paused: the observer's estimates go on, no command
        assert pipe.transition('deactivate', ['controller']) == {'controller': True}
        pipe.spin_until(lambda: False, 0.3)
        n, stopped = len(errors), time.monotonic()
        assert pipe.spin_until(lambda: len(errors) > n + 100, 60)
        assert [w for w in commands.messages if w > stopped] == []
        assert all(pipe.transition('deactivate', ['plant', 'observer', 'monitor']).values())
        assert all(pipe.transition('cleanup').values())
        assert pipe.states() == dict.fromkeys(nodes, 'unconfigured')


def test_composed_node_process_driven_by_the_lifecycle_services(ros_context, tmp_path):
    """``composed_node plant observer controller`` with autostart:=false: ros2 lifecycle set."""
    params = [arg for k, v in LOOP.items() for arg in ('-p', f'{k}:={v}')]
    argv = [node_executable('composed_node'), 'plant', 'observer', 'controller',
            '--ros-args', '-r', '__ns:=/lc_composed', *params, '-p', 'autostart:=false',
            '-p', 'use_sim_time:=true', '-p', 'plant.publish_clock:=true',
            '-p', 'plant.real_time_factor:=0.5']
    proc = Process(argv, log_path=str(tmp_path / 'composed.log'))
    client = rclpy.create_node('lifecycle_client', namespace='/lc_composed', context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(client)
    commands = []
    client.create_subscription(JointState, 'commands_stamped',
                               lambda m: commands.append(time.monotonic()), RELIABLE)
    try:
        def spin(p, t):
            return spin_until(executor, p, t)
        nodes = {n: Lifecycle(client, f'/lc_composed/{n}_node', spin)
                 for n in ('controller', 'observer', 'plant')}
        assert {n: lc.state() for n, lc in nodes.items()} == dict.fromkeys(nodes, 'unconfigured')
        spin(lambda: False, 1.0)
        assert commands == []
        for label in ('configure', 'activate'):
            assert all(lc.set(label) for lc in nodes.values()), label
        assert {n: lc.state() for n, lc in nodes.items()} == dict.fromkeys(nodes, 'active')
        assert spin(lambda: len(commands) > 50, 120), proc.output()[-3000:]
        assert proc.proc.poll() is None
    finally:
        code = proc.stop()
        client.destroy_node()
        executor.shutdown()
    out = proc.output()
    assert code == 0, out[-2000:]
    assert 'taken directly, not over DDS' in out, out[-2000:]


def test_an_error_in_a_transition_goes_to_on_error_and_is_reported(ros_context):
    """Not a bad parameter: on_error logs it, /diagnostics says ERROR with it; configured later."""
    with Pipeline(ros_context, MATCHED, nodes=('observer',),
                  observer={'autostart': False}) as pipe:
        diag = pipe.record('/diagnostics', DiagnosticArray, 100,
                           transform=lambda m: [(s.name, s.level[0], s.message)
                                                for s in m.status])
        obs = Lifecycle(pipe.probe, '/beam/observer_node', pipe.spin_until)
        node = pipe.observer

        def broken():
            raise RuntimeError('the model builder broke')
        node.configure_node = broken            # (the instance's: the class keeps its own)
        assert not obs.set('configure')
        assert obs.state() == 'unconfigured'
        assert 'RuntimeError: the model builder broke' in node.lifecycle_failure
        assert pipe.spin_until(lambda: any(
            name.endswith('observer_node: lifecycle') and level == 2 and 'broke' in message
            for status in diag.messages for name, level, message in status), 10)
        del node.configure_node
        assert obs.set('configure') and obs.state() == 'inactive'
        assert node.lifecycle_failure == ''


def test_a_destroyed_node_leaves_the_graph_without_a_garbage_collection(ros_context):
    """destroy_node finalizes the lifecycle state machine: no node or service left to the GC."""
    import gc
    from beam_observer.ros.plant_node import PlantNode
    probe = rclpy.create_node('graph_probe', namespace='/beam', context=ros_context)
    gc.disable()                            # (what a collection would otherwise do at random)
    try:
        node = PlantNode(context=ros_context, namespace='/beam', parameter_overrides=[
            Parameter('autostart', value=False)])

        def seen():
            names = {name for name, _ in probe.get_node_names_and_namespaces()}
            services = {s for s, _ in probe.get_service_names_and_types()
                        if s.startswith('/beam/plant_node/')}
            return 'plant_node' in names, '/beam/plant_node/get_state' in services

        def wait_for(expected):
            deadline = time.monotonic() + 10
            while seen() != expected and time.monotonic() < deadline:
                time.sleep(0.05)
            return seen() == expected

        assert wait_for((True, True)), seen()
        node.destroy_node()
        assert wait_for((False, False)), f'(in the graph, get_state offered) = {seen()}'
        node.destroy_node()                 # (twice: nothing left to destroy, no error)
    finally:
        gc.enable()
        probe.destroy_node()


def test_a_node_whose_constructor_raises_leaves_the_graph_at_once(ros_context):
    """A bad parameter at autostart: the half-built node is destroyed before the error."""
    import gc
    from beam_observer.core.errors import ParameterError
    from beam_observer.ros.plant_node import PlantNode
    probe = rclpy.create_node('graph_probe', namespace='/beam', context=ros_context)
    gc.disable()                            # (what a collection would otherwise do at random)
    try:
        with pytest.raises(ParameterError):
            PlantNode(context=ros_context, namespace='/beam', parameter_overrides=[
                Parameter('plant.rate', value=-5.0)])
        deadline = time.monotonic() + 3
        while time.monotonic() < deadline:  # (discovery would show it within this)
            names = {name for name, _ in probe.get_node_names_and_namespaces()}
            assert 'plant_node' not in names, names
            time.sleep(0.1)
    finally:
        gc.enable()
        probe.destroy_node()


AFTER_DESTROY = """
import sys, rclpy
from rclpy.parameter import Parameter
from beam_observer.ros.plant_node import PlantNode
rclpy.init(domain_id=int(sys.argv[1]))
node = PlantNode(parameter_overrides=[Parameter('autostart', value=False)])
node.destroy_node()
for call in (node.trigger_configure, node.trigger_shutdown,
             lambda: node._state_machine.current_state):
    try:
        call()
        print('no error')
    except Exception as err:
        print(type(err).__name__)
rclpy.shutdown()
"""


def test_a_lifecycle_call_after_destroy_node_raises_and_does_not_crash(ros_environment):
    """The node raises where rclpy would read a finalized machine through a null pointer."""
    import subprocess
    import sys
    done = subprocess.run([sys.executable, '-c', AFTER_DESTROY, str(ros_environment)],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, (done.returncode, done.stderr[-2000:])   # -11: segfault
    assert done.stdout.split() == ['InvalidHandle'] * 3, done.stdout


CHURN = """
import sys, time, rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
rclpy.init()
node = rclpy.create_node('churner', namespace=sys.argv[1])
end = time.monotonic() + float(sys.argv[2])
qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
while time.monotonic() < end:
    sub = node.create_subscription(JointState, 'inputs', lambda m: None, qos)
    time.sleep(0.007)
    node.destroy_subscription(sub)
    time.sleep(0.005)
"""


@pytest.mark.slow
def test_plant_survives_lifecycle_cycles_while_a_subscriber_churns(ros_context, tmp_path):
    """
    Forty deactivate, cleanup, configure, activate cycles, a subscription churning meanwhile.

    A regression test: publishers with a ``matched`` event handler made rclpy
    7.1.6's events executor take an event of a publisher the cleanup had just
    destroyed, and the plant died within a few cycles (ros2/rclpy#1644;
    `beam_observer.ros.params.Subscribed` polls instead).
    """
    import sys
    proc = NodeProcess(node_executable('plant_node'),
                       ['-r', '__ns:=/lc_churn', '-p', 'modes:=6', '-p', 'use_sim_time:=false',
                        '-p', 'plant.wait_for_subscribers:=0'],
                       log_path=str(tmp_path / 'plant.log'))
    churn = Process([sys.executable, '-c', CHURN, '/lc_churn', '120'],
                    log_path=str(tmp_path / 'churn.log'))
    client = rclpy.create_node('lifecycle_client', context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(client)
    try:
        plant = Lifecycle(client, '/lc_churn/plant_node', lambda p, t: spin_until(executor, p, t))
        assert plant.state() == 'active'
        for cycle in range(40):
            for label in ('deactivate', 'cleanup', 'configure', 'activate'):
                assert plant.set(label), (cycle, label, proc.output()[-2000:])
            assert proc.proc.poll() is None, (cycle, proc.output()[-2000:])
        assert plant.state() == 'active'
    finally:
        churn.kill()
        assert proc.stop() == 0, proc.output()[-2000:]
        client.destroy_node()
        executor.shutdown()
