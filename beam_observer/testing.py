"""
Launch-free pytest harness for beam_observer (and packages that build on it).

Real rclpy and real DDS, no mocks.  Use it from a ``conftest.py``::

    pytest_plugins = ['beam_observer.testing']

and then, in a test::

    def test_converges(ros_context):
        with Pipeline(ros_context, {'modes': 8}) as pipe:
            errors = pipe.record('error_norm_sq', Float64)
            assert pipe.spin_until(lambda: len(errors) > 100, timeout=30)

Fixtures
--------
ros_environment (session)
    A private ``ROS_DOMAIN_ID`` for this test session (so parallel sessions
    on one machine never cross-talk), discovery limited to localhost, and a
    temporary ``ROS_LOG_DIR``.  Subprocesses inherit it.
ros_context
    An initialised ``rclpy.Context`` on that domain, shut down afterwards.

Helpers
-------
`spin_until`, `Pipeline` (the three nodes, or four with the controller, in
one executor with parameter overrides and remappings), `Recorder`, `colcon_build`, `installed_env`,
`node_executable` (an installed node executable, found as ``ros2 run``
finds it: the ament index of a sourced workspace first, then the virtual
environment), `venv_executable`, `Process` and `NodeProcess` (a command,
or an installed node executable, run as a separate process and stopped
with SIGINT).
"""

import gc
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from typing import Any, Callable, Dict, Iterator, List, Mapping, Optional, Sequence

from beam_observer.ros.executables import find_executable
import pytest
import rclpy
from rclpy.executors import Executor
from rclpy.node import Node
from rclpy.parameter import Parameter

DOMAIN_ENV = 'ROS_DOMAIN_ID'


def session_domain_id() -> int:
    """
    Return a ROS domain id for this process: ``BEAM_OBSERVER_TEST_DOMAIN`` or from the PID.

    Ids 1..100 are used (Fast DDS ports stay below the ephemeral range).
    """
    fixed = os.environ.get('BEAM_OBSERVER_TEST_DOMAIN')
    return int(fixed) if fixed else 1 + os.getpid() % 100


@pytest.fixture(scope='session')
def ros_environment() -> Iterator[int]:
    """Isolate this session's DDS traffic; yield the domain id."""
    domain = session_domain_id()
    saved = {k: os.environ.get(k) for k in (DOMAIN_ENV, 'ROS_AUTOMATIC_DISCOVERY_RANGE',
                                            'ROS_LOG_DIR')}
    logdir = tempfile.mkdtemp(prefix='beam_observer_roslog_')
    os.environ[DOMAIN_ENV] = str(domain)
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    os.environ['ROS_LOG_DIR'] = logdir
    yield domain
    for k, v in saved.items():
        if v is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = v


@pytest.fixture
def ros_context(ros_environment: int) -> Iterator[rclpy.Context]:
    """
    Yield an initialised rclpy Context on the session's domain.

    At the end, before the context shuts down, a garbage collection
    finalizes whatever the test left for one (a node not destroyed, an
    executor not shut down) here, while nothing spins, rather than at a
    random point of a later test with the middleware's threads busy
    (`beam_observer.ros.managed.ManagedNode.destroy_node`).
    """
    context = rclpy.Context()
    context.init(domain_id=ros_environment)
    try:
        yield context
    finally:
        gc.collect()
        context.try_shutdown()


def spin_until(executor: Executor, predicate: Callable[[], Any], timeout: float,
               step: float = 0.005) -> bool:
    """
    Spin `executor` until ``predicate()`` is true or `timeout` wall seconds pass.

    Parameters
    ----------
    executor : rclpy.executors.Executor
        The executor holding the nodes.
    predicate : callable
        Checked after every spin step.
    timeout : float
        Wall-clock seconds.
    step : float
        ``spin_once`` timeout (s).

    Returns
    -------
    bool
        Whether the predicate became true.

    """
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        executor.spin_once(timeout_sec=step)
    return bool(predicate())


def parameters(overrides: Mapping[str, Any]) -> List[Parameter]:
    """Turn ``{'observer.gains': [...], ...}`` into a list of rclpy Parameters."""
    return [Parameter(name, value=value) for name, value in overrides.items()]


class Recorder:
    """
    Subscribe to a topic and keep every message (or a function of it).

    Parameters
    ----------
    node : rclpy.node.Node
        The node to create the subscription on.
    topic : str
        Topic name (relative names resolve in the node's namespace).
    msg_type : type
        Message class.
    qos : QoSProfile or int
        QoS of the subscription.
    transform : callable, optional
        Stored instead of the message, e.g. ``lambda m: m.data``.

    """

    def __init__(self, node: Node, topic: str, msg_type: type, qos: Any = 100,
                 transform: Optional[Callable[[Any], Any]] = None) -> None:
        self.messages = []
        self._transform = transform or (lambda m: m)
        self.subscription = node.create_subscription(msg_type, topic, self._on, qos)

    def _on(self, msg):
        self.messages.append(self._transform(msg))

    def __len__(self) -> int:
        return len(self.messages)

    def __getitem__(self, i: int) -> Any:
        return self.messages[i]


class Pipeline:
    """
    Plant, observer, monitor (and controller) in one executor, with parameter overrides.

    Parameters
    ----------
    context : rclpy.Context
        From the `ros_context` fixture.
    overrides : dict, optional
        Parameter values for every node (dotted names); per-node extras in
        `plant`, `observer`, `monitor`, `controller`.
    namespace : str
        Namespace of the three nodes.
    sim_time : bool
        Run on simulated time driven by the plant (``plant.publish_clock``
        and ``use_sim_time`` on every node).
    nodes : tuple of str
        Which of ``plant``, ``observer``, ``monitor``, ``controller`` to
        start: ``nodes=('plant', 'observer', 'monitor', 'controller')`` closes
        the loop (``controller_node``: u = -K zbar on ``commands``; its
        gains from ``controller.*``).  A controller whose design fails the
        spillover check raises `ParameterError` here, as the executable
        exits with status 2.
    plant, observer, monitor, controller : dict, optional
        Extra overrides for one node.
    remap : dict, optional
        Per node, ``{'plant': {'outputs': 'outputs_raw'}}``: topic remappings.
    executor : {'events', 'single'}, optional
        The executor (`beam_observer.ros.runner.make_executor`); by default the
        ``executor`` parameter's value in `overrides`, else its default.
    composed : bool
        As ``composed_node`` runs them: each node hands what it publishes to
        the nodes here that take it (plant -> observer: inputs, outputs;
        observer -> controller: estimate; controller -> plant: commands),
        which take none of it over DDS (`beam_observer.ros.composed.connect`).
    params_files : sequence of str
        ROS 2 parameter files every node takes, in order, as ``--ros-args
        --params-file F`` on the command line of ``ros2 run`` (for example
        the ``calibrated.yaml`` of ``beam-observer identify``); `overrides`
        and the per-node extras win over them.

    Notes
    -----
    The nodes are managed: with ``autostart: False`` among the overrides
    they wait unconfigured and `transition` drives them (``configure``,
    ``activate``, ...), as ``ros2 lifecycle set`` would.

    """

    def __init__(self, context: rclpy.Context, overrides: Optional[Mapping[str, Any]] = None,
                 namespace: str = 'beam', sim_time: bool = True,
                 nodes: Sequence[str] = ('plant', 'observer', 'monitor'),
                 plant: Optional[Mapping[str, Any]] = None,
                 observer: Optional[Mapping[str, Any]] = None,
                 monitor: Optional[Mapping[str, Any]] = None,
                 controller: Optional[Mapping[str, Any]] = None,
                 remap: Optional[Mapping[str, Mapping[str, str]]] = None,
                 executor: Optional[str] = None, composed: bool = False,
                 params_files: Sequence[str] = ()) -> None:
        from beam_observer.ros.controller_node import ControllerNode
        from beam_observer.ros.monitor_node import MonitorNode
        from beam_observer.ros.observer_node import ObserverNode
        from beam_observer.ros.plant_node import PlantNode
        from beam_observer.ros.runner import effective_executor, make_executor
        from beam_observer.config.settings import param
        self.context = context
        common = dict(overrides or {})
        common['executor'] = executor or common.get('executor', param('executor').default)
        common['use_sim_time'] = sim_time
        extra = {'plant': dict(plant or {}), 'observer': dict(observer or {}),
                 'monitor': dict(monitor or {}), 'controller': dict(controller or {})}
        if sim_time:
            extra['plant'].setdefault('plant.publish_clock', True)
        classes = {'plant': PlantNode, 'observer': ObserverNode, 'monitor': MonitorNode,
                   'controller': ControllerNode}
        unknown = [name for name in nodes if name not in classes]
        if unknown:
            raise ValueError(f'Pipeline: nodes {unknown} are not among {tuple(classes)}')
        self.nodes = {}
        try:
            for name in nodes:
                rules = [arg for old, new in (remap or {}).get(name, {}).items()
                         for arg in ('-r', f'{old}:={new}')]
                rules += [arg for path in params_files for arg in ('--params-file', str(path))]
                node = classes[name](context=context, namespace=namespace,
                                     cli_args=['--ros-args', *rules] if rules else None,
                                     parameter_overrides=parameters({**common, **extra[name]}))
                self.nodes[name] = node
        except BaseException:
            for node in self.nodes.values():    # the nodes already built: none left behind
                node.destroy_node()
            raise
        self.connected = []
        if composed:
            from beam_observer.ros.composed import connect_nodes
            self.connected = connect_nodes(self.nodes)
        # (events falls back to single for nodes it cannot serve: runner.effective_executor)
        self.executor_kind = effective_executor(common['executor'], self.nodes.values())
        self.executor = make_executor(self.executor_kind, context)
        for node in self.nodes.values():
            self.executor.add_node(node)
        self.probe = rclpy.create_node('test_probe', namespace=namespace, context=context)
        self.executor.add_node(self.probe)

    # The nodes by kind: PlantNode, ObserverNode, MonitorNode, ControllerNode.
    plant = property(lambda self: self.nodes['plant'], doc='The PlantNode.')
    observer = property(lambda self: self.nodes['observer'], doc='The ObserverNode.')
    monitor = property(lambda self: self.nodes['monitor'], doc='The MonitorNode.')
    controller = property(lambda self: self.nodes['controller'], doc='The ControllerNode.')

    # Order of the nodes for each transition: the sources start last and stop first.
    _ORDER = ('monitor', 'controller', 'observer', 'plant')

    def transition(self, label: str, names: Optional[Sequence[str]] = None) -> Dict[str, bool]:
        """
        Drive the nodes through the lifecycle transition `label` (``configure``, ...).

        As ``ros2 lifecycle set <node> <label>`` does, in process (the nodes
        are managed: `beam_observer.ros.managed`).  ``configure`` and
        ``activate`` take the consumers first and the plant last, the other
        transitions the plant first, so that no sample is lost to a node
        not yet started.

        Parameters
        ----------
        label : str
            ``configure``, ``activate``, ``deactivate``, ``cleanup`` or ``shutdown``.
        names : sequence of str, optional
            Which nodes (default: all of this pipeline's).

        Returns
        -------
        dict
            name -> whether its transition succeeded.

        """
        from rclpy.lifecycle import TransitionCallbackReturn
        order = [n for n in self._ORDER if n in self.nodes and (names is None or n in names)]
        if label not in ('configure', 'activate'):
            order.reverse()
        return {name: getattr(self.nodes[name], f'trigger_{label}')()
                == TransitionCallbackReturn.SUCCESS for name in order}

    def states(self) -> Dict[str, str]:
        """Return each node's lifecycle state (``unconfigured``, ``inactive``, ``active``)."""
        return {name: node.lifecycle_state for name, node in self.nodes.items()}

    def record(self, topic: str, msg_type: type, qos: Any = 1000,
               transform: Optional[Callable[[Any], Any]] = None) -> Recorder:
        """Return a `Recorder` on `topic` (created on the probe node)."""
        return Recorder(self.probe, topic, msg_type, qos, transform)

    def spin_until(self, predicate: Callable[[], Any], timeout: float) -> bool:
        """Spin until ``predicate()`` or `timeout` wall seconds (see `spin_until`)."""
        return spin_until(self.executor, predicate, timeout)

    def destroy(self) -> None:
        """Destroy every node and the executor."""
        for node in list(self.nodes.values()) + [self.probe]:
            self.executor.remove_node(node)
            node.destroy_node()
        self.executor.shutdown()

    def __enter__(self) -> 'Pipeline':
        return self

    def __exit__(self, *exc: Any) -> None:
        self.destroy()


def node_executable(name: str, package: str = 'beam_observer') -> str:
    """
    Return the path of an installed node executable, found as ``ros2 run`` finds it.

    ``<prefix>/lib/<package>/<name>`` for the prefix the ament index gives
    (``AMENT_PREFIX_PATH``: a workspace whose ``install/setup.bash`` is
    sourced, as under ``colcon test``), else beside ``sys.executable``
    (``pip install -e .`` in the virtual environment of ``make test``).
    Raises `FileNotFoundError` naming both places if neither has it.
    """
    return find_executable(name, package)


def venv_executable(name: str) -> str:
    """
    Path of a node executable beside this Python (``pip install -e .``), found or not.

    Only the virtual environment's copy; tests should use `node_executable`,
    which also finds a colcon workspace's installed executables.
    """
    return os.path.join(os.path.dirname(sys.executable), name)


def colcon_build(package_dir: str, workspace: str, timeout: float = 300) -> str:
    """
    Build the package with colcon in `workspace` (never in the source tree).

    Parameters
    ----------
    package_dir : str
        Directory holding ``package.xml``.
    workspace : str
        Where ``build/``, ``install/`` and ``log/`` go.
    timeout : float
        Seconds.

    Returns
    -------
    str
        The package's install prefix, ``<workspace>/install/beam_observer``.

    """
    colcon = os.path.join(os.path.dirname(sys.executable), 'colcon')
    if not os.access(colcon, os.X_OK):
        colcon = shutil.which('colcon') or colcon     # a system-wide ROS install
    proc = subprocess.run([colcon, 'build', '--base-paths', package_dir], cwd=workspace,
                          capture_output=True, text=True, timeout=timeout)
    if proc.returncode != 0:
        raise RuntimeError(f'colcon build failed:\n{proc.stdout}\n{proc.stderr}')
    return os.path.join(workspace, 'install', 'beam_observer')


def installed_env(prefix: str) -> Dict[str, str]:
    """Environment in which the installed executables run (what setup.bash sets)."""
    site = os.path.join(prefix, 'lib', f'python{sys.version_info[0]}.{sys.version_info[1]}',
                        'site-packages')
    env = dict(os.environ)
    env['PYTHONPATH'] = site + os.pathsep + env.get('PYTHONPATH', '')
    env['AMENT_PREFIX_PATH'] = prefix + os.pathsep + env.get('AMENT_PREFIX_PATH', '')
    env['PYTHONUNBUFFERED'] = '1'
    return env


class Process:
    """
    A command run as a separate process, its stdout and stderr in a log file.

    Parameters
    ----------
    argv : list of str
        The command.
    env : dict, optional
        Environment (see `installed_env`).
    log_path : str, optional
        File for the process's stdout and stderr.

    """

    def __init__(self, argv: Sequence[str], env: Optional[Mapping[str, str]] = None,
                 log_path: Optional[str] = None) -> None:
        self.log_path = log_path or tempfile.mktemp(prefix='beam_node_', suffix='.log')
        self._log = open(self.log_path, 'w')
        self.proc = subprocess.Popen(list(argv), env=env, stdout=self._log,
                                     stderr=subprocess.STDOUT)
        self.pid = self.proc.pid

    def stop(self, timeout: float = 10.0) -> int:
        """Stop with SIGINT (a clean rclpy shutdown); SIGKILL if it does not exit."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
        return self.wait(timeout)

    def kill(self) -> None:
        """Kill the process at once (SIGKILL), as a crash would; its log stays readable."""
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
        self._log.close()

    def wait(self, timeout: float) -> int:
        """Wait for the process to exit by itself (SIGKILL after `timeout`); its status."""
        try:
            self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self._log.close()
        return self.proc.returncode

    def output(self) -> str:
        """Everything the process printed so far."""
        if not self._log.closed:
            self._log.flush()
        with open(self.log_path) as fh:
            return fh.read()


class NodeProcess(Process):
    """
    An installed node executable run as a separate process.

    Parameters
    ----------
    executable : str
        Path, e.g. ``<prefix>/lib/beam_observer/ros/observer_node``.
    ros_args : list of str
        After ``--ros-args``, e.g. ``['--params-file', 'config/beam.yaml']``.
    env : dict
        Environment (see `installed_env`).
    log_path : str, optional
        File for the process's stdout and stderr.

    """

    def __init__(self, executable: str, ros_args: Sequence[str] = (),
                 env: Optional[Mapping[str, str]] = None,
                 log_path: Optional[str] = None) -> None:
        super().__init__([executable, '--ros-args', *ros_args], env, log_path)


def write_plant_bag(path, settings, seconds, dt=1e-3, namespace='/beam', truth=True,
                    storage='mcap', latency_ns=50_000, compress=False, shuffle_block=0,
                    recv_quantum_ns=0):
    """
    Write a bag of the modal plant as `record` writes it: inputs, outputs (and true_state).

    The samples are `beam_observer.studies.samples.plant_samples` of `settings`
    over `seconds`; `storage` ``mcap`` or ``sqlite3``, zstd chunks with
    `compress`, the receive times `latency_ns` after the stamps.

    ``shuffle_block > 1``: the samples arrive out of stamp order, shuffled
    within blocks of that many samples (receive times still increasing).
    ``recv_quantum_ns > 0``: receive times rounded up to multiples of it, as a
    recorder on simulated time writes them (many messages per log time, the
    clock as coarse as ``/clock`` comes; up, so that no stamp is ahead of it).
    """
    from rosbags.rosbag2 import StoragePlugin, Writer
    from beam_observer.core.units import NS
    from beam_observer.recorded.codec import encode_joint_state, JOINT_STATE, typestore
    from beam_observer.recorded.writer import METADATA_VERSION
    from beam_observer.studies.samples import plant_samples
    import numpy as np
    system = settings.system()
    plugin = StoragePlugin.MCAP if storage == 'mcap' else StoragePlugin.SQLITE3
    writer = Writer(path, version=METADATA_VERSION, storage_plugin=plugin)
    if compress:                 # zstd chunks (what ros2 bag record's MCAP presets write)
        from rosbags.rosbag2 import CompressionFormat, CompressionMode
        writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    writer.open()
    ts = typestore()
    c_in = writer.add_connection(f'{namespace}/inputs', JOINT_STATE, typestore=ts)
    c_out = writer.add_connection(f'{namespace}/outputs', JOINT_STATE, typestore=ts)
    c_true = writer.add_connection(f'{namespace}/true_state', JOINT_STATE, typestore=ts) \
        if truth else None
    samples = list(plant_samples(settings, seconds, dt))
    if shuffle_block > 1:
        rng = np.random.default_rng(1)
        for start in range(0, len(samples), shuffle_block):
            block = samples[start:start + shuffle_block]
            samples[start:start + shuffle_block] = [block[i] for i in
                                                    rng.permutation(len(block))]
    for k, (stamp, u, y, xi, eta) in enumerate(samples):
        recv = samples[0][0] + k * int(round(dt * NS)) + latency_ns
        step = 1000
        if recv_quantum_ns:
            recv, step = -(-recv // recv_quantum_ns) * recv_quantum_ns, 0
        writer.write(c_in, recv, encode_joint_state(stamp, system.input_names, effort=u))
        writer.write(c_out, recv + step,
                     encode_joint_state(stamp, system.output_names, position=y))
        if c_true is not None:
            writer.write(c_true, recv + 2 * step, encode_joint_state(
                stamp, system.mode_names, position=xi, velocity=eta))
    writer.close()
    return path
