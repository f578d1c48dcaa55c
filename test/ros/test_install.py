"""Colcon install layout, and the installed executables as separate processes."""

import os

from beam_observer.ros.messages import stamp_to_ns
from beam_observer.testing import colcon_build, installed_env, node_executable, NodeProcess
from beam_observer.testing import spin_until
import numpy as np
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), '..', '..'))
CONFIG = os.path.join(ROOT, 'config', 'beam.yaml')
# the three nodes of the estimation pipeline, and every installed node executable
PIPELINE = ('plant_node', 'observer_node', 'monitor_node')
EXECUTABLES = PIPELINE + ('controller_node',)
# and the one that runs several of them in one process
INSTALLED = EXECUTABLES + ('composed_node',)


@pytest.fixture(scope='module')
def install_prefix(tmp_path_factory):
    """Build the package once with colcon in a temporary workspace."""
    return colcon_build(ROOT, str(tmp_path_factory.mktemp('ws')))


def test_colcon_install_layout(install_prefix):
    """``ros2 run`` looks in lib/<pkg>; the ament index marker and share files exist."""
    for name in INSTALLED:
        path = os.path.join(install_prefix, 'lib', 'beam_observer', name)
        assert os.access(path, os.X_OK), path
    share = os.path.join(install_prefix, 'share')
    assert os.path.exists(os.path.join(share, 'ament_index', 'resource_index', 'packages',
                                       'beam_observer'))
    for rel in ('package.xml', 'config/beam.yaml', 'launch/beam_observer.launch.py'):
        assert os.path.exists(os.path.join(share, 'beam_observer', rel)), rel


def test_node_executable_finds_the_workspace_install_first(install_prefix, monkeypatch):
    """With the workspace on AMENT_PREFIX_PATH (as after setup.bash), its lib/ wins."""
    monkeypatch.setenv('AMENT_PREFIX_PATH', install_prefix)
    for name in INSTALLED:
        assert node_executable(name) == os.path.join(install_prefix, 'lib', 'beam_observer',
                                                     name)


def test_installed_nodes_as_processes_converge(install_prefix, ros_environment, tmp_path):
    """
    Run the three installed executables with --params-file config/beam.yaml in /beam.

    The test's own subscribers see ``error_norm_sq`` fall by orders of magnitude.
    Judged over 8 s of *sample time* (stamps of ``error``), so a loaded machine that
    runs the real-time plant slower than 1 kHz only makes the test take longer.  The
    model predicts a fall of about 5e-9 over any 8 s after the first second; 1e-3 is
    asked, which still holds if a loaded observer loses two samples in three.
    """
    env = installed_env(install_prefix)
    lib = os.path.join(install_prefix, 'lib', 'beam_observer')
    context = rclpy.Context()
    context.init(domain_id=ros_environment)
    node = rclpy.create_node('install_probe', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    norms, stamped = [], []
    reliable = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
    node.create_subscription(Float64, '/beam/error_norm_sq', lambda m: norms.append(m.data),
                             reliable)
    node.create_subscription(JointState, '/beam/error', lambda m: stamped.append(
        (stamp_to_ns(m.header.stamp) / 1e9,
         float(np.sum(np.square(m.position)) + np.sum(np.square(m.velocity))))), reliable)
    # the matched plant (plant.modes = modes): the error falls to round-off; the
    # config's 100-mode plant would stop at its spillover floor (test_spillover_pipeline)
    procs = [NodeProcess(os.path.join(lib, name),
                         ['-r', '__ns:=/beam', '--params-file', CONFIG, '-p', 'plant.modes:=16'],
                         env, str(tmp_path / f'{name}.log'))
             for name in PIPELINE]
    try:
        got = spin_until(executor, lambda: len(stamped) > 0 and len(norms) > 0, 30)
        assert got, 'no error topics; logs:\n' + '\n'.join(p.output()[-2000:] for p in procs)
        t_first = stamped[0][0]
        assert spin_until(executor, lambda: stamped[-1][0] - t_first > 8.0, 90), \
            f'sample time advanced only {stamped[-1][0] - t_first:.2f} s'
        assert stamped[-1][1] < 1e-3 * stamped[0][1], (stamped[0], stamped[-1], len(stamped))
        e = np.array(norms)
        assert e[-1] < 1e-3 * e[0], (e[0], e[-1], len(e))
        for p in procs:
            assert p.proc.poll() is None, p.output()
    finally:
        codes = [p.stop() for p in procs]
        node.destroy_node()
        executor.shutdown()
        context.try_shutdown()
    assert codes == [0, 0, 0], [p.output()[-1500:] for p in procs]


def test_installed_node_refuses_bad_parameters(install_prefix, ros_environment, tmp_path):
    """An invalid parameter: exit status 2 and one line naming it, no traceback."""
    env = installed_env(install_prefix)
    exe = os.path.join(install_prefix, 'lib', 'beam_observer', 'observer_node')
    for args, name in ((['-p', 'observer.gains:=[6.0, -1.0, 6.0, 6.0, 6.0]'], 'observer.gains'),
                       (['-p', 'beam.sensor_positions:=[0.075, 2.5]'], 'beam.sensor_positions'),
                       (['-p', 'observer.method:=euler'], 'observer.method'),
                       (['-p', 'modes:=0'], 'modes')):
        p = NodeProcess(exe, ['--params-file', CONFIG, *args], env,
                        str(tmp_path / 'bad.log'))
        p.proc.wait(60)
        out = p.output()
        p.stop()
        assert p.proc.returncode == 2, out
        lines = [line for line in out.strip().splitlines() if line]
        assert len(lines) == 1 and name in lines[0] and 'Traceback' not in out, out


class _Recorded:
    """Stand-in for a launch action or substitution: records its arguments."""

    def __init__(self, *args, **kwargs):
        self.args, self.kwargs = args, kwargs


def _fake_launch_modules():
    """``launch`` and ``launch_ros`` are not on PyPI: record what the file builds."""
    import types

    def kind(name):
        return type(name, (_Recorded,), {})
    kinds = {'launch': {'LaunchDescription': kind('LaunchDescription')},
             'launch.actions': {name: kind(name) for name in (
                 'DeclareLaunchArgument', 'LogInfo', 'OpaqueFunction', 'RegisterEventHandler')},
             'launch.event_handlers': {'OnProcessExit': kind('OnProcessExit'),
                                       'OnShutdown': kind('OnShutdown')},
             'launch.substitutions': {'LaunchConfiguration': kind('LaunchConfiguration')},
             'launch_ros': {},
             'launch_ros.actions': {'Node': kind('Node')}}
    modules = {}
    for name, attrs in kinds.items():
        module = types.ModuleType(name)
        module.__dict__.update(attrs)
        modules[name] = module
    return modules


def _launch(arguments, given):
    """
    Run the file's OpaqueFunction as ``ros2 launch`` would, with `given` over the defaults.

    The launch configurations are the arguments' default values (a default that is a
    LaunchConfiguration is that configuration's value) with `given` over them.
    """
    import types
    values = {}
    for name, kwargs in arguments.items():
        default = kwargs['default_value']
        if type(default).__name__ == 'LaunchConfiguration':
            default = given.get(default.args[0], values.get(default.args[0]))
        values[name] = given.get(name, default)
    return values, types.SimpleNamespace(launch_configurations=values)


def test_launch_file_describes_the_installed_nodes(install_prefix, monkeypatch, tmp_path):
    """
    The installed launch file, evaluated against recording stand-ins for launch/launch_ros.

    Checks what a Jazzy ``ros2 launch`` would get: the three installed executables under
    /beam, the installed params file, use_sim_time on every node, and under sim time a
    plant that publishes /clock (otherwise every node would wait for a clock nobody drives);
    the controller only with ``controller:=true`` (default false), and then an observer that
    publishes each sample's estimate at once and a damped plant shared with the controller's
    check (issue 23.5); a params_file that does not exist stops it before any node, in one
    line (issue 23.6).
    """
    import importlib.util
    import sys
    from beam_observer.config.launching import LaunchArgumentError
    for name, module in _fake_launch_modules().items():
        monkeypatch.setitem(sys.modules, name, module)
    monkeypatch.setenv('AMENT_PREFIX_PATH', install_prefix)
    path = os.path.join(install_prefix, 'share', 'beam_observer', 'launch',
                        'beam_observer.launch.py')
    spec = importlib.util.spec_from_file_location('beam_observer_launch', path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    description = module.generate_launch_description()
    (actions,) = description.args
    arguments = {a.args[0] if a.args else a.kwargs['name']: a.kwargs
                 for a in actions if type(a).__name__ == 'DeclareLaunchArgument'}
    assert set(arguments) == {'use_sim_time', 'params_file', 'overlay_file', 'publish_clock',
                              'controller', 'damping_ratio', 'composed', 'monitor_nice'}
    assert arguments['monitor_nice']['default_value'] == '10'
    assert arguments['overlay_file']['default_value'] == ''
    assert arguments['controller']['default_value'] == 'false'
    assert arguments['composed']['default_value'] == 'false'
    # empty: simulated time with the controller, else the wall clock (launch_plan)
    assert arguments['use_sim_time']['default_value'] == ''
    assert arguments['damping_ratio']['default_value'] == ''
    params_file = arguments['params_file']['default_value']
    assert params_file == os.path.join(install_prefix, 'share', 'beam_observer', 'config',
                                       'beam.yaml') and os.path.exists(params_file)
    # publish_clock defaults to the value of use_sim_time
    assert arguments['publish_clock']['default_value'].args == ('use_sim_time',)
    (opaque,) = [a for a in actions if type(a).__name__ == 'OpaqueFunction']
    start = opaque.kwargs['function']
    for given in ({}, {'use_sim_time': 'true'}, {'controller': 'true'},
                  {'controller': 'true', 'use_sim_time': 'true', 'damping_ratio': '0.004'}):
        values, context = _launch(arguments, given)
        built = start(context)
        nodes = [a.kwargs for a in built if type(a).__name__ == 'Node']
        controller = values['controller'] == 'true'
        expected = EXECUTABLES if controller else PIPELINE
        assert [n['executable'] for n in nodes] == list(expected), given
        handlers = [a.args[0] for a in built if type(a).__name__ == 'RegisterEventHandler']
        assert sorted(type(h).__name__ for h in handlers) == (
            ['OnProcessExit', 'OnShutdown'] if controller else []), given
        sim = values['use_sim_time'] == 'true' or (controller and not values['use_sim_time'])
        for node in nodes:
            assert node['package'] == 'beam_observer' and node['namespace'] == 'beam'
            # the monitor niced (monitor_nice, default 10); the others: launch's own prefix
            assert node.get('prefix') == ('nice -n 10' if node['executable'] == 'monitor_node'
                                          else None), node
            # launch names a process after cmd[0]: with a prefix, `nice`, unless exec_name
            assert node.get('exec_name') == ('monitor_node' if node.get('prefix') else None)
            assert node['name'] == node['executable'] and 'condition' not in node
            assert os.access(os.path.join(install_prefix, 'lib', 'beam_observer',
                                          node['executable']), os.X_OK)
            file_param, overrides = node['parameters']
            assert file_param == params_file
            assert overrides['use_sim_time'] is sim
            if node['executable'] == 'plant_node':
                assert overrides['plant.publish_clock'] is sim
            if node['executable'] in ('controller_node', 'observer_node'):
                assert overrides.get('observer.publish') == ('sample' if controller else None)
            # one damping: the plant's, and the model's of the observer and the controller
            damping = float(given.get('damping_ratio', 0.002)) if controller else None
            if node['executable'] == 'plant_node':
                assert overrides.get('plant.damping_ratio') == damping, given
            if node['executable'] in ('controller_node', 'observer_node'):
                assert overrides.get('beam.damping_ratio') == damping, given
                assert 'plant.damping_ratio' not in overrides, given
        notes = [a.kwargs['msg'] for a in built if type(a).__name__ == 'LogInfo']
        # the controller's damping, and its simulated time when use_sim_time is not given
        assert len(notes) == ((controller and 'damping_ratio' not in given)
                              + (controller and 'use_sim_time' not in given)), notes
        if controller:
            (on_exit,) = [h for h in handlers if type(h).__name__ == 'OnProcessExit']
            assert on_exit.kwargs['target_action'].kwargs['executable'] == 'controller_node'
            event = type('Exited', (), {'returncode': 2})()
            (said,) = on_exit.kwargs['on_exit'](event, context)
            assert 'status 2' in said.kwargs['msg']
            (on_shutdown,) = [h for h in handlers if type(h).__name__ == 'OnShutdown']
            (again,) = on_shutdown.kwargs['on_shutdown'](None, context)
            assert again.kwargs['msg'] == said.kwargs['msg']       # said again at the end
    # ros2 launch --launch-prefix: after the monitor's nice, launch's own for the others
    values, context = _launch(arguments, {'monitor_nice': '5'})
    context.launch_configurations['launch-prefix'] = 'valgrind'
    prefixes = {a.kwargs['executable']: a.kwargs.get('prefix') for a in start(context)
                if type(a).__name__ == 'Node'}
    assert prefixes == {'plant_node': None, 'observer_node': None,
                        'monitor_node': 'nice -n 5 valgrind'}
    # composed:=true: the same nodes as one composed_node, each with its own overrides
    from beam_observer.config.settings import load_parameter_file
    for given in ({'composed': 'true'},
                  {'composed': 'true', 'controller': 'true', 'use_sim_time': 'true'}):
        values, context = _launch(arguments, given)
        built = start(context)
        (node,) = [a.kwargs for a in built if type(a).__name__ == 'Node']
        controller = values['controller'] == 'true'
        sim = values['use_sim_time'] == 'true' or (controller and not values['use_sim_time'])
        expected = EXECUTABLES if controller else PIPELINE
        assert node['executable'] == 'composed_node' and node['package'] == 'beam_observer'
        assert node['namespace'] == 'beam' and 'name' not in node      # each keeps its own
        assert node['arguments'] == list(expected)
        assert os.access(os.path.join(install_prefix, 'lib', 'beam_observer', 'composed_node'),
                         os.X_OK)
        file_param, generated = node['parameters']
        assert file_param == params_file
        for name in expected:
            view = load_parameter_file(generated, name)
            assert view['use_sim_time'] is sim, name
            assert view.get('plant.publish_clock') == (sim if name == 'plant_node' else None)
            assert view.get('observer.publish') == (
                'sample' if controller and name in ('observer_node', 'controller_node')
                else None), name
        handlers = [a.args[0] for a in built if type(a).__name__ == 'RegisterEventHandler']
        (on_exit,) = [h for h in handlers if type(h).__name__ == 'OnProcessExit']
        assert on_exit.kwargs['target_action'].kwargs['executable'] == 'composed_node'
        event = type('Exited', (), {'returncode': 2})()
        (said,) = on_exit.kwargs['on_exit'](event, context)
        assert 'composed_node exited with status 2' in said.kwargs['msg']
        os.unlink(generated)
    # overlay_file (identify's calibrated.yaml): after params_file, before the overrides,
    # on every node, alone or composed
    overlay = tmp_path / 'calibrated.yaml'
    overlay.write_text('/**:\n  ros__parameters:\n    beam:\n      body_mass: 0.46\n')
    for given in ({'overlay_file': str(overlay)},
                  {'overlay_file': str(overlay), 'composed': 'true', 'controller': 'true'}):
        _, context = _launch(arguments, given)
        nodes = [a.kwargs for a in start(context) if type(a).__name__ == 'Node']
        assert nodes, given
        for node in nodes:
            assert node['parameters'][:2] == [params_file, str(overlay)], node
            assert len(node['parameters']) == 3
    # a mistyped params_file or overlay_file: one line, no node
    for name in ('params_file', 'overlay_file'):
        _, context = _launch(arguments, {name: str(tmp_path / 'bean.yaml')})
        with pytest.raises(LaunchArgumentError) as err:
            start(context)
        assert f'{name}:=' in str(err.value) and 'bean.yaml' in str(err.value)
        assert '\n' not in str(err.value)
