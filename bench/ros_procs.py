"""
The processes of the ROS benchmarks (rows 4 and 5), one role per process.

``python bench/ros_procs.py ROLE ...`` where ROLE is

``dut``
    The node under test in a `SingleThreadedExecutor` (``--executor
    events``: rclpy's ``EventsExecutor``): ``observer`` (the
    current ``ObserverNode``), ``legacy`` (the node with the callbacks of
    commit 238f165, `legacy_observer_node`), ``relay`` (a bare rclpy node
    that takes each ``outputs`` sample and publishes one JointState the size
    of the observer's estimate on ``estimate``, stamped with the sample's
    stamp, from a message built once: the floor of "receive a sample,
    publish an estimate") or ``listener`` (the relay without its publish:
    the floor of "receive a sample"; it offers ``estimate`` so that the sink
    is ready, and never publishes on it).  Every 50 ms it records its counters (samples
    taken, samples folded in, timer ticks, its CPU time); on SIGINT it writes
    them as JSON.
``source``
    Publishes ``outputs`` (and with ``--inputs`` also ``inputs``) as the
    plant does (same names, QoS and sizes), stamped with the wall clock at
    the moment of publishing, at each rate of ``--rates`` for ``--duration``
    s with ``--pause`` s between rates.  It waits for the DUT to subscribe
    and for the sink to be ready.  It writes every stamp it sent, the
    segments, and the CPU time of the given processes (``/proc/PID/stat``)
    at the start and end of each segment.
``sink``
    Subscribes ``estimate`` (reliable, depth 1000, as a ROS default
    subscriber) and records, per message, its stamp, the wall time it was
    received and its status; writes them on SIGINT.

All clocks are the wall clock (``use_sim_time`` false): a stamp taken by
one process and a receive time taken by another are comparable on one
machine.
"""

import argparse
import json
import os
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)

import beam_observer.blas  # noqa: E402,F401  (first: one BLAS thread)
from beam_observer.config.settings import Settings  # noqa: E402
from beam_observer.ros.messages import JointStateWriter  # noqa: E402
from harness import cpu_seconds, machine_busy  # noqa: E402
import numpy as np  # noqa: E402
import rclpy  # noqa: E402
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
import yaml  # noqa: E402

STATS_PERIOD = 0.05


class Relay:
    """The bare relay: one ``outputs`` sample in, one estimate-sized JointState out."""

    def __init__(self, node, modes, settings, publish=True):
        from beam_observer.ros.params import result_qos, sample_qos
        self.node = node
        self.taken = 0
        self.publish = publish
        n = modes
        self.out = JointStateWriter([f'mode_{j + 1}' for j in range(n)], ('position', 'velocity'))
        self.zeros = np.zeros(n)
        self.pub = node.create_publisher(JointState, 'estimate', result_qos(settings))
        node.create_subscription(JointState, 'outputs', self.on_outputs, sample_qos(settings))

    def on_outputs(self, msg):
        """Republish at once, with the sample's stamp (the listener: count only)."""
        self.taken += 1
        if not self.publish:
            return
        stamp = msg.header.stamp
        self.pub.publish(self.out.fill(stamp.sec * 1_000_000_000 + stamp.nanosec, self.zeros,
                                       self.zeros, frame_id='corrected'))

    def counters(self):
        """Return ``(taken, folded, ticks)``."""
        return self.taken, self.taken, 0


class Observed:
    """Counters of an `ObserverNode` under test."""

    def __init__(self, node):
        self.node = node

    def counters(self):
        """Return ``(taken, folded, ticks)``."""
        est = self.node.estimator
        return est.processed + est.pending, est.processed, self.node.rate.total


class CallbackClock:
    """Accumulate the CPU time (this thread's) spent inside wrapped callbacks."""

    seconds = 0.0

    @classmethod
    def wrap(cls, func):
        """Return `func` timed into `seconds`."""
        clock = time.thread_time

        def timed(*args):
            start = clock()
            try:
                return func(*args)
            finally:
                cls.seconds += clock() - start
        return timed


def parse_params(items):
    """``['modes=40', 'observer.rate=2000.0']`` to a dict (values read as YAML)."""
    out = {}
    for item in items or ():
        name, _, value = item.partition('=')
        out[name] = yaml.safe_load(value)
    return out


def _start(name, namespace):
    """Initialise rclpy and return a plain node `name` in `namespace`."""
    rclpy.init()
    return rclpy.create_node(name, namespace=namespace)


def _stop_signals():
    """
    Take SIGINT as the executables do (`beam_observer.ros.runner.StopSignals`).

    Returns the runner module and the `StopSignals`, in its start-up phase.
    The executables' watchdog exits (status 0, no cleanup) 1.8 s after the
    signal; a record needs the cleanup, so allow 15 s (the harness waits 20).
    """
    import beam_observer.ros.runner as runner
    runner.STOP_GRACE = 15.0
    stop = runner.StopSignals('bench')
    stop.starting()
    return runner, stop


def _no_signal_handlers():
    from rclpy.signals import SignalHandlerOptions
    return SignalHandlerOptions.NO


def _done(node):
    """Destroy `node`, shut rclpy down; return the exit status 0."""
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


def _until_sigint(spin):
    """Run `spin` until SIGINT (or the context's shutdown) stops it."""
    try:
        spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:          # noqa: B902
        # a take interrupted by the SIGINT shutdown (see beam_observer/ros/runner.py)
        if rclpy.ok():
            raise


def run_dut(args):
    """
    Spin the node under test until SIGINT; write its counters.

    It stops as the package's executables do (`beam_observer.ros.runner`:
    the signal taken on a thread, a wake-up that ends the spin), not through
    rclpy's handler and a ``while rclpy.ok(): spin_for(...)`` loop, which
    twice in one make bench run (the ``10k events`` case, a 10 kHz timer
    under the events executor) did not stop within 20 s of SIGINT and was
    killed without a record.  Not reproduced alone (the old loop stopped in
    2 of 2 such runs, this one in 3 of 3), so that it cured it is not shown;
    the executables stop in 0.2-0.3 s at 10 kHz under either executor.
    """
    runner, stop = _stop_signals()
    rclpy.init(signal_handler_options=_no_signal_handlers())
    params = parse_params(args.param)
    params.setdefault('modes', args.modes)
    overrides = [Parameter(k, value=v) for k, v in params.items()]
    if args.kind in ('relay', 'listener'):
        Relay.on_outputs = CallbackClock.wrap(Relay.on_outputs)
        node = rclpy.create_node(f'{args.kind}_node', namespace=args.namespace)
        target = Relay(node, params['modes'], Settings({'modes': params['modes']}),
                       publish=args.kind == 'relay')
    else:
        if args.kind == 'legacy':
            from legacy_observer_node import LegacyObserverNode as cls
        else:
            from beam_observer.ros.observer_node import ObserverNode as cls
        for name in ('on_outputs', 'on_inputs', 'on_timer'):
            setattr(cls, name, CallbackClock.wrap(getattr(cls, name)))
        node = cls(namespace=args.namespace, parameter_overrides=overrides)
        target = Observed(node)
    rows = []

    def record():
        rows.append((time.time_ns(), *target.counters(), time.process_time(),
                     CallbackClock.seconds))

    node.create_timer(STATS_PERIOD, record)
    executor = runner.make_executor(args.executor)
    executor.add_node(node)
    profiler = None
    if args.profile:
        from pyinstrument import Profiler
        profiler = Profiler(interval=0.0005)
        profiler.start()
    _until_sigint(lambda: runner.spin(executor, stop, node.context))
    stop.stopping()
    stop.close()        # stopped: no watchdog exit while the record is written
    record()
    if profiler is not None:
        profiler.stop()
        with open(args.profile, 'w') as fh:
            fh.write(profiler.output_text(unicode=False, color=False, show_all=True))
    with open(args.out, 'w') as fh:
        json.dump({'pid': os.getpid(), 'rows': rows}, fh)
    return _done(node)


def run_sink(args):
    """
    Record every estimate until SIGINT.

    Stops as `run_dut` does: with rclpy's handler a take under way when the
    signal shut the context down failed (``RuntimeError: Unable to convert
    call argument``) before ``rclpy.ok()`` turned false, so the sink died
    without its record (once, at 10 kHz).
    """
    runner, stop = _stop_signals()
    rclpy.init(signal_handler_options=_no_signal_handlers())
    node = rclpy.create_node('bench_sink', namespace=args.namespace)
    stamps, received, corrected = [], [], []
    clock = time.time_ns

    def on_estimate(msg):
        received.append(clock())
        s = msg.header.stamp
        stamps.append(s.sec * 1_000_000_000 + s.nanosec)
        corrected.append(msg.header.frame_id == 'corrected')

    sub = node.create_subscription(
        JointState, 'estimate', on_estimate,
        QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                   history=HistoryPolicy.KEEP_LAST))
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    if stop.spinning(executor.wake):
        ready = False
        while not stop.requested.is_set():
            executor.spin_once(timeout_sec=0.05)
            if not ready and sub.get_publisher_count() > 0:
                ready = True
                open(args.ready, 'w').close()
    stop.stopping()
    stop.close()
    np.savez(args.out, stamp=np.array(stamps, dtype=np.int64),
             received=np.array(received, dtype=np.int64),
             corrected=np.array(corrected, dtype=bool))
    return _done(node)


def run_source(args):
    """Publish the rate ladder; write stamps, segments and CPU times."""
    from beam_observer.ros.params import sample_qos
    node = _start('bench_source', args.namespace)
    settings = Settings({'modes': 1})
    system_names = (['body_displacement'] + [f'curvature_{i + 1}' for i in range(4)],
                    ['body_force', 'piezo_1', 'piezo_2'])
    pub_y = node.create_publisher(JointState, 'outputs', sample_qos(settings))
    pub_u = node.create_publisher(JointState, 'inputs', sample_qos(settings, 'qos.inputs'))
    y_msg = JointStateWriter(system_names[0])
    u_msg = JointStateWriter(system_names[1], ('effort',))
    pids = [int(p) for p in args.pids.split(',')] if args.pids else []
    pids.append(os.getpid())
    deadline = time.monotonic() + args.wait
    while time.monotonic() < deadline:
        if pub_y.get_subscription_count() > 0 and (not args.ready
                                                   or os.path.exists(args.ready)):
            break
        time.sleep(0.02)
    else:
        print('source: no subscriber/sink ready', file=sys.stderr)
    time.sleep(args.settle)
    rng = np.random.default_rng(0)
    y = rng.standard_normal(5) * 1e-3
    u = rng.standard_normal(3) * 1e-2
    sent = []
    segments = []
    wall = time.time_ns
    for rate in args.rates:
        period = 1.0 / rate
        cpu0 = [cpu_seconds(p) for p in pids] + [machine_busy()]
        w0 = wall()
        t = t0 = time.perf_counter()
        end = t0 + args.duration
        n0 = len(sent)
        late = 0
        while True:
            now = time.perf_counter()
            if now >= end:
                break
            while t <= now:
                stamp = wall()
                if args.inputs:
                    pub_u.publish(u_msg.fill(stamp, u))
                pub_y.publish(y_msg.fill(stamp, y))
                sent.append(stamp)
                t += period
            if now - t > 0.005:      # more than 5 ms behind: the source cannot keep up
                late += 1
                t = now
            gap = t - time.perf_counter()
            if gap > 0.0002:
                time.sleep(gap - 0.0001)
        w1 = wall()
        cpu1 = [cpu_seconds(p) for p in pids] + [machine_busy()]
        segments.append({'rate': rate, 'start': w0, 'end': w1, 'first': n0, 'last': len(sent),
                         'cpu0': cpu0, 'cpu1': cpu1, 'late': late})
        time.sleep(args.pause)
    with open(args.out, 'w') as fh:
        json.dump({'segments': segments, 'pids': pids}, fh)
    np.save(args.out + '.stamps.npy', np.array(sent, dtype=np.int64))
    return _done(node)


def main(argv=None):
    """Command line (see the module docstring)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    sub = parser.add_subparsers(dest='role', required=True)
    dut = sub.add_parser('dut')
    dut.add_argument('--kind', choices=('observer', 'legacy', 'relay', 'listener'), required=True)
    dut.add_argument('--modes', type=int, default=40)
    dut.add_argument('--executor', choices=('single', 'events'), default='single')
    dut.add_argument('--param', action='append', help='name=value (YAML)')
    dut.add_argument('--namespace', default='beam')
    dut.add_argument('--out', required=True)
    dut.add_argument('--profile', help='write a pyinstrument call tree here')
    sink = sub.add_parser('sink')
    sink.add_argument('--namespace', default='beam')
    sink.add_argument('--out', required=True)
    sink.add_argument('--ready', required=True)
    src = sub.add_parser('source')
    src.add_argument('--rates', type=float, nargs='+', required=True)
    src.add_argument('--duration', type=float, default=2.0)
    src.add_argument('--pause', type=float, default=0.4)
    src.add_argument('--settle', type=float, default=0.3)
    src.add_argument('--wait', type=float, default=30.0)
    src.add_argument('--inputs', action='store_true')
    src.add_argument('--pids', default='')
    src.add_argument('--ready', default='')
    src.add_argument('--namespace', default='beam')
    src.add_argument('--out', required=True)
    args = parser.parse_args(argv)
    return {'dut': run_dut, 'sink': run_sink, 'source': run_source}[args.role](args)


if __name__ == '__main__':
    sys.exit(main())
