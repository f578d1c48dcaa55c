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
`spin_until`, `Pipeline` (the three nodes in one executor with parameter
overrides and remappings), `Recorder`, `colcon_build`, `installed_env`,
`venv_executable`, `Process` and `NodeProcess` (a command, or an installed
node executable, run as a separate process and stopped with SIGINT).
"""

import os
import signal
import subprocess
import sys
import tempfile
import time

import pytest
import rclpy
from rclpy.parameter import Parameter

DOMAIN_ENV = 'ROS_DOMAIN_ID'


def session_domain_id():
    """
    Return a ROS domain id for this process: ``BEAM_OBSERVER_TEST_DOMAIN`` or from the PID.

    Ids 1..100 are used (Fast DDS ports stay below the ephemeral range).
    """
    fixed = os.environ.get('BEAM_OBSERVER_TEST_DOMAIN')
    return int(fixed) if fixed else 1 + os.getpid() % 100


@pytest.fixture(scope='session')
def ros_environment():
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
def ros_context(ros_environment):
    """Yield an initialised rclpy Context on the session's domain."""
    context = rclpy.Context()
    context.init(domain_id=ros_environment)
    try:
        yield context
    finally:
        context.try_shutdown()


def spin_until(executor, predicate, timeout, step=0.005):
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


def parameters(overrides):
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

    def __init__(self, node, topic, msg_type, qos=100, transform=None):
        self.messages = []
        self._transform = transform or (lambda m: m)
        self.subscription = node.create_subscription(msg_type, topic, self._on, qos)

    def _on(self, msg):
        self.messages.append(self._transform(msg))

    def __len__(self):
        return len(self.messages)

    def __getitem__(self, i):
        return self.messages[i]


class Pipeline:
    """
    Plant, observer and monitor in one executor, with parameter overrides.

    Parameters
    ----------
    context : rclpy.Context
        From the `ros_context` fixture.
    overrides : dict, optional
        Parameter values for every node (dotted names); per-node extras in
        `plant`, `observer`, `monitor`.
    namespace : str
        Namespace of the three nodes.
    sim_time : bool
        Run on simulated time driven by the plant (``plant.publish_clock``
        and ``use_sim_time`` on every node).
    nodes : tuple of str
        Which of ``plant``, ``observer``, ``monitor`` to start.
    plant, observer, monitor : dict, optional
        Extra overrides for one node.
    remap : dict, optional
        Per node, ``{'plant': {'outputs': 'outputs_raw'}}``: topic remappings.
    executor : {'events', 'single'}, optional
        The executor (`beam_observer.runner.make_executor`); by default the
        ``executor`` parameter's value in `overrides`, else its default.

    """

    def __init__(self, context, overrides=None, namespace='beam', sim_time=True,
                 nodes=('plant', 'observer', 'monitor'), plant=None, observer=None,
                 monitor=None, remap=None, executor=None):
        from beam_observer.monitor_node import MonitorNode
        from beam_observer.observer_node import ObserverNode
        from beam_observer.plant_node import PlantNode
        from beam_observer.runner import make_executor
        from beam_observer.settings import BY_NAME
        self.context = context
        common = dict(overrides or {})
        common['executor'] = executor or common.get('executor', BY_NAME['executor'].default)
        self.executor = make_executor(common['executor'], context)
        common['use_sim_time'] = sim_time
        extra = {'plant': dict(plant or {}), 'observer': dict(observer or {}),
                 'monitor': dict(monitor or {})}
        if sim_time:
            extra['plant'].setdefault('plant.publish_clock', True)
        classes = {'plant': PlantNode, 'observer': ObserverNode, 'monitor': MonitorNode}
        self.nodes = {}
        for name in nodes:
            rules = [arg for old, new in (remap or {}).get(name, {}).items()
                     for arg in ('-r', f'{old}:={new}')]
            node = classes[name](context=context, namespace=namespace,
                                 cli_args=['--ros-args', *rules] if rules else None,
                                 parameter_overrides=parameters({**common, **extra[name]}))
            self.nodes[name] = node
            self.executor.add_node(node)
        self.probe = rclpy.create_node('test_probe', namespace=namespace, context=context)
        self.executor.add_node(self.probe)

    @property
    def plant(self):
        """Return the PlantNode."""
        return self.nodes['plant']

    @property
    def observer(self):
        """Return the ObserverNode."""
        return self.nodes['observer']

    @property
    def monitor(self):
        """Return the MonitorNode."""
        return self.nodes['monitor']

    def record(self, topic, msg_type, qos=1000, transform=None):
        """Return a `Recorder` on `topic` (created on the probe node)."""
        return Recorder(self.probe, topic, msg_type, qos, transform)

    def spin_until(self, predicate, timeout):
        """Spin until ``predicate()`` or `timeout` wall seconds (see `spin_until`)."""
        return spin_until(self.executor, predicate, timeout)

    def destroy(self):
        """Destroy every node and the executor."""
        for node in list(self.nodes.values()) + [self.probe]:
            self.executor.remove_node(node)
            node.destroy_node()
        self.executor.shutdown()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.destroy()


def venv_executable(name):
    """Path of a node executable installed beside this Python (``pip install -e .``)."""
    return os.path.join(os.path.dirname(sys.executable), name)


def colcon_build(package_dir, workspace, timeout=300):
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
    proc = subprocess.run([colcon, 'build', '--base-paths', package_dir], cwd=workspace,
                          capture_output=True, text=True, timeout=timeout)
    if proc.returncode != 0:
        raise RuntimeError(f'colcon build failed:\n{proc.stdout}\n{proc.stderr}')
    return os.path.join(workspace, 'install', 'beam_observer')


def installed_env(prefix):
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

    def __init__(self, argv, env=None, log_path=None):
        self.log_path = log_path or tempfile.mktemp(prefix='beam_node_', suffix='.log')
        self._log = open(self.log_path, 'w')
        self.proc = subprocess.Popen(list(argv), env=env, stdout=self._log,
                                     stderr=subprocess.STDOUT)
        self.pid = self.proc.pid

    def stop(self, timeout=10.0):
        """Stop with SIGINT (a clean rclpy shutdown); SIGKILL if it does not exit."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
        return self.wait(timeout)

    def kill(self):
        """Kill the process at once (SIGKILL), as a crash would."""
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()

    def wait(self, timeout):
        """Wait for the process to exit by itself (SIGKILL after `timeout`); its status."""
        try:
            self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self._log.close()
        return self.proc.returncode

    def output(self):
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
        Path, e.g. ``<prefix>/lib/beam_observer/observer_node``.
    ros_args : list of str
        After ``--ros-args``, e.g. ``['--params-file', 'config/beam.yaml']``.
    env : dict
        Environment (see `installed_env`).
    log_path : str, optional
        File for the process's stdout and stderr.

    """

    def __init__(self, executable, ros_args=(), env=None, log_path=None):
        super().__init__([executable, '--ros-args', *ros_args], env, log_path)
