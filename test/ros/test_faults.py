"""Faults: processes killed and restarted, dropped samples, a cut network link, load."""

import json
import os
import shutil
import subprocess
import sys
import time
import warnings

from beam_observer.core.beam import BeamParameters
from beam_observer.core.modal import build_system
from beam_observer.core.observer import Observer
from beam_observer.core.plant import ModalPlant
from beam_observer.ros.messages import stamp_to_ns
from beam_observer.studies.analysis import paper_initial_error
from beam_observer.testing import node_executable, NodeProcess, Pipeline, spin_until
from diagnostic_msgs.msg import DiagnosticArray
import numpy as np
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), '..', '..'))
CONFIG = os.path.join(ROOT, 'config', 'beam.yaml')
RELIABLE = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
NS = 1e9


class Watch:
    """A probe in the test process: the stamped error and the diagnostics of one namespace."""

    def __init__(self, context, namespace):
        self.node = rclpy.create_node('fault_probe', namespace=namespace, context=context)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.errors = []       # (stamp s, ||e||^2, wall)
        self.diag = {}         # status name -> (level, message, wall)
        self.node.create_subscription(JointState, 'error', self._on_error, RELIABLE)
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, 100)

    def _on_error(self, msg):
        e2 = float(np.sum(np.square(msg.position)) + np.sum(np.square(msg.velocity)))
        self.errors.append((stamp_to_ns(msg.header.stamp) / NS, e2, time.monotonic()))

    def _on_diag(self, msg):
        for s in msg.status:
            self.diag[s.name] = (s.level[0], s.message, time.monotonic())

    def spin(self, predicate, timeout):
        return spin_until(self.executor, predicate, timeout)

    def wait(self, seconds):
        self.spin(lambda: False, seconds)

    def since(self, wall):
        return [(t, e) for t, e, w in self.errors if w >= wall]

    def close(self):
        self.node.destroy_node()
        self.executor.shutdown()


# The fault tests judge re-convergence by orders of magnitude fallen, so they run
# the matched plant (plant.modes = modes: the error falls to round-off); the
# config's 100-mode plant stops at its spillover floor (test_spillover_pipeline).
MATCHED = ['-p', 'plant.modes:=16']


def _start(name, namespace, args, tmp_path, env=None, tag=''):
    ros_args = ['-r', f'__ns:=/{namespace}', '--params-file', CONFIG, *MATCHED, *args]
    return NodeProcess(node_executable(name), ros_args, env,
                       str(tmp_path / f'{namespace}_{name}{tag}.log'))


def _from_peak(points):
    """Return the `points` ``(stamp, ||e||^2)`` from the largest error on."""
    if not points:
        return points
    k = max(range(len(points)), key=lambda i: points[i][1])
    return points[k:]


def _fell(points, orders):
    """Whether ||e||^2 fell by `orders` decades within `points` (after their first value)."""
    return len(points) > 10 and min(e for _, e in points) < 10 ** -orders * points[0][1]


@pytest.fixture
def context(ros_environment):
    ctx = rclpy.Context()
    ctx.init(domain_id=ros_environment)
    yield ctx
    ctx.try_shutdown()


SIM = ['-p', 'use_sim_time:=true']
CLOCK = ['-p', 'plant.publish_clock:=true']


# Seconds a restarted process may take to have its first estimate matched by the monitor
# (its Python start-up alone takes 3-6 s under load), and how many more processes are
# started if it never joins.
JOIN = 30.0
RETRIES = 2


def test_plant_killed_and_restarted(context, tmp_path):
    """Plant SIGKILLed: observer reports stale; restarted plant (clock from 0): re-convergence."""
    ns = 'restart_plant'
    watch = Watch(context, ns)
    observer = _start('observer_node', ns, SIM, tmp_path)
    monitor = _start('monitor_node', ns, SIM, tmp_path)
    plant = _start('plant_node', ns, SIM + CLOCK, tmp_path)
    procs = [observer, monitor, plant]
    try:
        assert watch.spin(lambda: _fell(watch.since(0), 3), 60), watch.errors[-3:]
        plant.kill()
        killed = time.monotonic()
        stale_key = f'/{ns}/observer_node: inputs'
        assert watch.spin(lambda: stale_key in watch.diag and watch.diag[stale_key][2] > killed
                          and 'stale' in watch.diag[stale_key][1], 10), watch.diag
        assert watch.diag[stale_key][0] == 1
        stale_at = time.monotonic()
        plant = procs[2] = _start('plant_node', ns, SIM + CLOCK, tmp_path, tag='_2')
        restarted = time.monotonic()
        last_old = max(t for t, _, w in watch.errors if w < killed)
        for attempt in range(3, 3 + RETRIES):
            if watch.spin(lambda: watch.since(restarted), JOIN):
                break
            # The restarted process is heard by no one: the rare discovery failure seen
            # with restarted observers (docs/ros_env_notes.md; once in CI for this test:
            # nothing matched in 60 s after the plant's restart).  Say what it looked
            # like and start another: the claim tested is re-convergence after a restart.
            warnings.warn(f'restarted plant never joined in {JOIN:g} s: '
                          + _why_silent(watch, ns, restarted, plant))
            plant.kill()
            watch.wait(1.0)
            plant = procs[2] = _start('plant_node', ns, SIM + CLOCK, tmp_path,
                                      tag=f'_{attempt}')
            restarted = time.monotonic()
        # the clock restarts at 0: the observer resets, then converges again
        assert watch.spin(lambda: _fell([p for p in watch.since(restarted) if p[0] < 30], 3),
                          60), watch.since(restarted)[-3:]
        # the restarted clock starts at 0: the observer sees time jump back and resets
        # (unless discovery was so slow that the new clock was already past the old one)
        first_new = watch.since(restarted)[0][0]
        assert 'estimate reset' in observer.output() or first_new > last_old
        assert watch.spin(lambda: 'outputs flowing' in watch.diag[stale_key][1], 10)
        print(f'plant restart: stale reported {stale_at - killed:.2f} s after the kill; '
              f'after restart ||e||^2 {watch.since(restarted)[0][1]:.2e} -> '
              f'{min(e for _, e in watch.since(restarted)):.2e}; '
              f"reset logged: {'estimate reset' in observer.output()}")
    finally:
        codes = [p.stop() for p in procs]
        watch.close()
    assert codes == [0, 0, 0], [p.output()[-800:] for p in procs]


def _why_silent(watch, ns, since, proc):
    """Describe a silent observer as the probe sees it: its statuses, the graph, its log."""
    statuses = {name.split(': ', 1)[-1]: (level, message[:160])
                for name, (level, message, wall) in watch.diag.items()
                if name.startswith(f'/{ns}/observer_node') and wall >= since}
    node = watch.node
    graph = {'estimate publishers': node.count_publishers(f'/{ns}/estimate'),
             'outputs publishers': node.count_publishers(f'/{ns}/outputs'),
             'outputs subscribers': node.count_subscribers(f'/{ns}/outputs'),
             '/clock subscribers': node.count_subscribers('/clock')}
    return (f'observer statuses since then {statuses or "none"}; graph {graph}; '
            f'its log ends {proc.output()[-600:]!r}')


def test_observer_killed_and_restarted(context, tmp_path):
    """Observer SIGKILLed and started again: its estimate converges again."""
    ns = 'restart_observer'
    watch = Watch(context, ns)
    procs = [_start('monitor_node', ns, SIM, tmp_path),
             _start('observer_node', ns, SIM, tmp_path),
             _start('plant_node', ns, SIM + CLOCK, tmp_path)]
    try:
        assert watch.spin(lambda: _fell(watch.since(0), 3), 60)
        at_kill = watch.errors[-1][1]
        procs[1].kill()
        watch.wait(1.0)
        procs[1] = _start('observer_node', ns, SIM, tmp_path, tag='_2')
        restarted = time.monotonic()
        for attempt in range(3, 3 + RETRIES):
            if watch.spin(lambda: watch.since(restarted), JOIN):
                break
            # Rare (1 in 50-150 starts into running streams under load here, once in
            # CI): the new observer hears nothing from the plant, neither /clock nor
            # outputs, over shared memory and UDPv4 alike; cause not found
            # (docs/ros_env_notes.md).  Say what it looked like and start another:
            # the claim tested is re-convergence after a restart.
            warnings.warn(f'restarted observer never joined in {JOIN:g} s: '
                          + _why_silent(watch, ns, restarted, procs[1]))
            procs[1].kill()
            watch.wait(1.0)
            procs[1] = _start('observer_node', ns, SIM, tmp_path, tag=f'_{attempt}')
            restarted = time.monotonic()
        # a fresh observer starts from zero: the error jumps to ~||z||^2, then falls (from
        # its peak: a monitor that lags on a loaded machine still matches some of the dead
        # observer's estimates after the restart, below the error at the kill; seen in CI,
        # 3.7e-7 then against 5.7e-6 at the kill)
        assert watch.spin(lambda: _fell(_from_peak(watch.since(restarted)), 3), 60), \
            (watch.since(restarted)[-3:], _why_silent(watch, ns, restarted, procs[1]))
        # the new observer's peak is above the error at the kill; how far above depends on
        # the new observer's wait for its inputs before its first estimate (1.1e-2 vs 1.7e-7
        # in one run, 5.8e-5 vs 5.7e-6 in a loaded CI run)
        after = watch.since(restarted)
        peak = _from_peak(after)[0][1]
        assert peak > at_kill, (peak, at_kill, after[:5])
        print(f'observer restart: ||e||^2 {at_kill:.2e} at the kill, first {after[0][1]:.2e} '
              f'and peak {peak:.2e} after the restart, then {min(e for _, e in after):.2e}')
    finally:
        codes = [p.stop() for p in procs]
        watch.close()
    assert codes == [0, 0, 0], [p.output()[-800:] for p in procs]


def test_twenty_percent_of_outputs_dropped_by_a_relay(ros_context):
    """A relay drops 20 % of outputs at random; the sampled observer still converges."""
    rng = np.random.default_rng(11)
    with Pipeline(ros_context, {'modes': 16, 'plant.modes': 16}, namespace='lossy',
                  plant={'plant.real_time_factor': 50.0},
                  remap={'plant': {'outputs': 'outputs_raw'}}) as pipe:
        from beam_observer.ros.params import sample_qos
        qos = sample_qos(pipe.plant.settings)
        relay_pub = pipe.probe.create_publisher(JointState, 'outputs', qos)
        passed = []

        def relay(msg):
            if rng.random() >= 0.2:
                relay_pub.publish(msg)
                passed.append(1)
            else:
                passed.append(0)

        pipe.probe.create_subscription(JointState, 'outputs_raw', relay, qos)
        mon = pipe.monitor
        assert pipe.spin_until(lambda: mon.last_stamp is not None and mon.last_stamp > 20e9,
                               240)
        dropped = 1 - np.mean(passed)
        assert 0.17 < dropped < 0.23, dropped
        # 80 % of the corrections: the model predicts ~1e-19 at 20 s; ask for 1e-15
        assert mon.last < 1e-15 * mon.first, (mon.first, mon.last)
        print(f'relay: dropped {dropped:.1%} of {len(passed)} outputs; ||e||^2 fell '
              f'{np.log10(mon.first / mon.last):.1f} orders in 20 s')


@pytest.mark.slow
def test_million_sampled_steps_at_40_modes():
    """
    Run 10^6 sampled steps at N = 40: finite, ||e|| never increases, energy conserved (u = 0).

    Two runs.  The error itself (the observer on the zero plant, zbar = -e) must
    never increase, to 1e-12 relative, over all 10^6 steps.  The plant with the
    observer beside it must stay finite with ``|z|^2`` conserved to 1e-9; there
    ``z - zbar`` bottoms out at the round-off of ``|z|``, below which it only
    fluctuates.
    """
    system = build_system(BeamParameters(), 40)
    z0 = paper_initial_error(system)
    n = 1_000_000
    err = Observer(system, [6.0] * 5, 1e-3, initial_state=-z0)
    y0 = np.zeros(5)
    prev = np.sum(z0 ** 2)
    worst = 0.0
    for k in range(n):
        err.step(y0)
        if k % 50 == 0:
            e = float(err.xi @ err.xi + err.eta @ err.eta)
            worst = max(worst, (e - prev) / prev)
            prev = e
    assert np.all(np.isfinite(err.state)) and worst <= 1e-12, worst
    assert prev < 1e-40 * np.sum(z0 ** 2)

    plant = ModalPlant(system, 1e-3, z0)
    obs = Observer(system, [6.0] * 5, 1e-3)
    energy0 = plant.energy()
    floor = 1e-26 * energy0
    prev, worst = np.sum(z0 ** 2), 0.0
    for k in range(n):
        obs.step(plant.output())
        plant.step()
        if k % 100 == 0:
            e = np.sum((plant.xi - obs.xi) ** 2) + np.sum((plant.eta - obs.eta) ** 2)
            assert np.isfinite(e)
            if prev > floor:
                worst = max(worst, (e - prev) / prev)
            prev = e
    assert np.all(np.isfinite(obs.state)) and np.all(np.isfinite(plant.state))
    assert worst <= 1e-12, worst
    assert prev < floor
    assert abs(plant.energy() / energy0 - 1) < 1e-9
    print(f'10^6 steps: error-map run {float(err.xi @ err.xi + err.eta @ err.eta):.3e}, '
          f'plant-observer ||e||^2 {prev:.3e} (floor {floor:.1e}), energy drift '
          f'{plant.energy() / energy0 - 1:.2e}')


@pytest.mark.slow
def test_four_pipelines_at_1khz_at_once(context, tmp_path):
    """Four pipelines (12 processes, real time, 1 kHz) on this 2-core machine."""
    spaces = [f'load{k}' for k in range(4)]
    watches = {ns: Watch(context, ns) for ns in spaces}
    procs = []
    for ns in spaces:
        procs += [_start('monitor_node', ns, [], tmp_path), _start('observer_node', ns, [],
                                                                   tmp_path),
                  _start('plant_node', ns, [], tmp_path)]
    try:
        start = time.monotonic()
        done = {}
        while len(done) < 4 and time.monotonic() - start < 150:
            for ns, w in watches.items():
                w.wait(0.05)
                if ns not in done and _fell(w.since(0), 6):
                    done[ns] = w.errors[-1][0] - w.errors[0][0]
        assert len(done) == 4, {ns: (len(w.errors), w.errors[-1:]) for ns, w in watches.items()}
        rates = {}
        for ns, w in watches.items():
            key = f'/{ns}/observer_node: rate'
            assert w.spin(lambda: key in w.diag, 10)
            rates[ns] = w.diag[key][1]
        print('observer rates under 4x load:', json.dumps(rates, indent=1))
        print('sample time to fall 6 orders:', done)
    finally:
        for p in procs:
            p.stop()
        for w in watches.values():
            w.close()


# -- two hosts: network namespaces joined by a veth pair ---------------------------------
NETNS = ('bo_plant', 'bo_obs')
VETH = ('bo_veth_p', 'bo_veth_o')
ADDR = ('10.231.77.1', '10.231.77.2')


def _ip(*args, check=True):
    return subprocess.run(['ip', *args], capture_output=True, text=True, check=check)


@pytest.fixture
def two_hosts():
    """Two network namespaces joined by a veth pair; skip with the reason if impossible."""
    if shutil.which('ip') is None:
        pytest.skip('iproute2 (ip) is not installed')
    for ns in NETNS:
        _ip('netns', 'del', ns, check=False)
    probe = _ip('netns', 'add', NETNS[0], check=False)
    if probe.returncode != 0:
        pytest.skip(f'cannot create network namespaces here: {probe.stderr.strip()}')
    try:
        _ip('netns', 'add', NETNS[1])
        _ip('link', 'add', VETH[0], 'netns', NETNS[0], 'type', 'veth', 'peer', 'name', VETH[1],
            'netns', NETNS[1])
        for ns, dev, addr in zip(NETNS, VETH, ADDR):
            _ip('-n', ns, 'addr', 'add', f'{addr}/24', 'dev', dev)
            _ip('-n', ns, 'link', 'set', dev, 'up')
            _ip('-n', ns, 'link', 'set', 'lo', 'up')
            # A host on a LAN routes through its interface (multicast included).  Without
            # a route beyond the /24, Fast DDS discovery across the pair was found to fail
            # on this machine at times, even with static peers.
            _ip('-n', ns, 'route', 'add', 'default', 'dev', dev)
        yield
    finally:
        for ns in NETNS:
            _ip('netns', 'del', ns, check=False)


PROBE = os.path.join(os.path.dirname(os.path.abspath(__file__)), 'netns_probe.py')


def test_link_cut_between_two_hosts(two_hosts, ros_environment, tmp_path):
    """Plant on one host, observer and monitor on another; the link goes down for 2 s."""
    def env_for(i):
        return dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='SUBNET',
                    ROS_STATIC_PEERS=ADDR[1 - i], FASTDDS_BUILTIN_TRANSPORTS='UDPv4',
                    PYTHONUNBUFFERED='1')

    def in_ns(i, argv, log):
        return subprocess.Popen(['ip', 'netns', 'exec', NETNS[i], *argv], env=env_for(i),
                                stdout=open(tmp_path / log, 'w'), stderr=subprocess.STDOUT)

    args = ['--ros-args', '-r', '__ns:=/beam', '--params-file', CONFIG, *MATCHED]
    record = tmp_path / 'probe.jsonl'
    procs = [in_ns(1, [node_executable('observer_node'), *args], 'observer.log'),
             in_ns(1, [node_executable('monitor_node'), *args], 'monitor.log'),
             in_ns(1, [sys.executable, PROBE, str(record)], 'probe.log'),
             in_ns(0, [node_executable('plant_node'), *args], 'plant.log')]

    def read():
        if not record.exists():
            return [], []
        rows = [json.loads(line) for line in record.read_text().splitlines() if line.strip()]
        return [r for r in rows if 'e' in r], [r for r in rows if 'diag' in r]

    def wait(predicate, timeout):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if predicate(*read()):
                return True
            time.sleep(0.2)
        return predicate(*read())

    try:
        assert wait(lambda e, d: len(e) > 100 and min(r['e'] for r in e) < 1e-3 * e[0]['e'],
                    60), (tmp_path / 'observer.log').read_text()[-2000:]
        cut = time.time()
        _ip('-n', NETNS[0], 'link', 'set', VETH[0], 'down')
        time.sleep(2.0)
        _ip('-n', NETNS[0], 'link', 'set', VETH[0], 'up')
        restored = time.time()
        assert wait(lambda e, d: any(r['wall'] > cut and 'stale' in r['diag'] and r['level'] == 1
                                     for r in d), 10)
        errors, _ = read()
        before = [r['e'] for r in errors if r['wall'] < cut]
        assert wait(lambda e, d: len([r for r in e if r['wall'] > restored + 1]) > 100, 30)
        errors, diags = read()
        after = [r for r in errors if r['wall'] > restored]
        assert any('outputs flowing' in r['diag'] for r in diags if r['wall'] > restored)
        # samples flow again and the error keeps falling (it re-converges after any jump)
        assert wait(lambda e, d: min(r['e'] for r in e if r['wall'] > restored)
                    < 1e-2 * max(r['e'] for r in e if r['wall'] > restored), 40)
        errors, _ = read()
        after = [r['e'] for r in errors if r['wall'] > restored]
        # the reliable input stream is repaired before the observer moves on
        # (observer.input_wait), so the outage costs samples, not accuracy
        assert max(after) < 10 * before[-1], (before[-1], max(after))
        print(f'link cut 2 s: ||e||^2 before {before[-1]:.2e}, after restore max '
              f'{max(after):.2e}, now {after[-1]:.2e}')
    finally:
        for p in procs:
            p.send_signal(2)
        for p in procs:
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
