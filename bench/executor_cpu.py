"""
Rows 4-5 extended: the goals of issue 13 measured side by side in one run.

Usage::

    .venv/bin/python bench/executor_cpu.py [--rounds R] [--window S] [--quick]

Every case runs as separate processes (the installed node executables, as
``ros2 run`` starts them, or the processes of ``bench/ros_procs.py``) on a
private domain, on the wall clock.  The cases of one round run one after
the other, in an order that is reversed every other round, and every ratio
is taken between cases of the same round; the table shows the median over
the rounds and the range (min - max), with the 1-minute load average of
``/proc/loadavg`` at each case (this machine is shared: load 5-15 from
other sessions is normal).  The cases:

- **per node at 1 kHz, N = 40**: plant, observer and monitor as three
  processes (``bench_pipeline_scaling.measure``: ``modes`` 40,
  ``plant.modes`` 100, plant and observer at 1 kHz), once with
  ``executor: events`` and once with ``executor: single``; CPU per process
  from ``/proc/PID/stat`` over the window, rates from the nodes'
  ``/diagnostics`` counters.  Beside them the **bare talker** written the
  way the rclpy tutorials write one (``rclpy.spin(node)``, one 1 kHz timer
  whose callback builds a ``JointState`` with 40 names, 40 positions and 40
  velocities and publishes it; `talker_main`), with one subscriber (this
  process) counting what it publishes.
- **10 kHz of samples, N = 40**: a dedicated publisher
  (``ros_procs.py source``: the plant's ``outputs``, stamped at publishing)
  at 10 kHz into the observer node with ``observer.rate`` 10000 and
  ``reorder_window`` 0, under each executor; handled samples and missed
  timer periods from the node's counters.  Beside it the floors of bare
  rclpy at 10 kHz on the events executor, from the same publisher: the bare
  relay (one estimate-sized publish per sample) and a bare listener (takes
  each sample, publishes nothing): when they do not keep up either, the
  miss is rclpy's on this machine, not the observer's.
- **latency with ``observer.publish: sample``**: the same publisher at
  1 kHz; p99 from a sample's stamp (its publish time) to the receipt of the
  first ``corrected`` estimate stamped at or after it, against the bare
  relay (``ros_procs.py dut --kind relay``: one estimate-sized JointState
  per sample) on the same executor (events).
- **the whole pipeline at 1 kHz**, N = 16 and N = 160 (``plant.modes``
  100 and 160): the total CPU of the three processes, events vs single.
"""

import argparse
import contextlib
import math
import os
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
if HERE not in sys.path:
    sys.path.insert(0, HERE)

import beam_observer.blas  # noqa: E402,F401  (first: one BLAS thread)
from harness import Cell, cpu_seconds, Goal, Section, Table  # noqa: E402
import numpy as np  # noqa: E402

NAME = 'executor_goals'
TITLE = ('4-5 (issue 13). Events executor vs single, a bare talker and a bare relay '
         '(one run, side by side)')
NODES = ('plant_node', 'observer_node', 'monitor_node')
TALKER_NAMES = 40


def talker_main(argv):
    """Run the tutorial talker: ``rclpy.spin``, one timer, JointState with 40 names."""
    import rclpy
    from rclpy.node import Node
    from sensor_msgs.msg import JointState

    class Talker(Node):
        def __init__(self):
            super().__init__('bare_talker')
            self.publisher_ = self.create_publisher(JointState, 'joint_states', 10)
            self.timer = self.create_timer(0.001, self.timer_callback)
            self.names = [f'mode_{j + 1}' for j in range(TALKER_NAMES)]
            self.i = 0

        def timer_callback(self):
            msg = JointState()
            msg.header.stamp = self.get_clock().now().to_msg()
            msg.name = self.names
            msg.position = [float(self.i + j) for j in range(TALKER_NAMES)]
            msg.velocity = [0.0] * TALKER_NAMES
            self.publisher_.publish(msg)
            self.i += 1

    rclpy.init(args=argv)
    node = Talker()
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, rclpy.executors.ExternalShutdownException):
        pass
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


def measure_talker(window, warmup=2.0):
    """Run the bare talker as a process; return its CPU (fraction of a core) and rate."""
    import tempfile

    import rclpy
    from beam_observer.testing import Process
    from rclpy.executors import SingleThreadedExecutor
    from ros_run import environment
    from sensor_msgs.msg import JointState
    work = tempfile.mkdtemp(prefix='beam_talker_')
    env = environment(work)
    proc = Process([sys.executable, os.path.abspath(__file__), 'talker'], env,
                   os.path.join(work, 'talker.log'))
    context = rclpy.Context()
    context.init(domain_id=int(env['ROS_DOMAIN_ID']))
    node = rclpy.create_node('talker_listener', context=context)
    count = [0]

    def on(_msg):
        count[0] += 1
    node.create_subscription(JointState, 'joint_states', on, 10)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)

    def spin(seconds, until=None):
        end = time.monotonic() + seconds
        while time.monotonic() < end and not (until and until()):
            executor.spin_once(timeout_sec=0.05)
    try:
        spin(60.0, lambda: count[0] > 100)
        spin(warmup)
        c0, n0, t0 = cpu_seconds(proc.pid), count[0], time.monotonic()
        spin(window)
        c1, n1, t1 = cpu_seconds(proc.pid), count[0], time.monotonic()
        return {'cpu': (c1 - c0) / (t1 - t0), 'rate': (n1 - n0) / (t1 - t0),
                'load': os.getloadavg()[0]}
    finally:
        proc.stop()
        executor.shutdown()
        node.destroy_node()
        context.try_shutdown()


PROFILED = {'plant_node': ('beam_observer.ros.plant_node', 'PlantNode'),
            'observer_node': ('beam_observer.ros.observer_node', 'ObserverNode'),
            'monitor_node': ('beam_observer.ros.monitor_node', 'MonitorNode')}


def profiled_class(name):
    """Return the class of pipeline node `name` (`PROFILED`)."""
    import importlib
    module, cls = PROFILED[name]
    return getattr(importlib.import_module(module), cls)


@contextlib.contextmanager
def node_in_process(name, values, executor, prefix):
    """
    Run pipeline node `name` in this process, the other two as the installed executables.

    All three get the parameters `values` (under ``/beam`` on a private
    domain, logs in a new temporary directory named from `prefix`); the node
    here (`profiled_class`) is added to a new `executor`
    (`beam_observer.ros.runner.make_executor`).  Yields ``(node, executor)``;
    on exit the processes are stopped and the node, the executor and the
    context are shut down.
    """
    import tempfile

    import rclpy
    from beam_observer.ros.runner import make_executor
    from beam_observer.testing import node_executable, NodeProcess
    from rclpy.parameter import Parameter
    from ros_run import environment
    work = tempfile.mkdtemp(prefix=prefix)
    env = environment(work)
    ros_args = ['-r', '__ns:=/beam']
    for k, v in values.items():
        ros_args += ['-p', f'{k}:={str(v).lower() if isinstance(v, bool) else v}']
    procs = [NodeProcess(node_executable(n), ros_args, env, os.path.join(work, f'{n}.log'))
             for n in NODES if n != name]
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    context = rclpy.Context()
    context.init(domain_id=int(env['ROS_DOMAIN_ID']))
    overrides = [Parameter(k, value=v) for k, v in values.items()]
    node = profiled_class(name)(context=context, namespace='beam', parameter_overrides=overrides)
    ex = make_executor(executor, context)
    ex.add_node(node)
    try:
        yield node, ex
    finally:
        for p in procs:
            p.stop()
        ex.shutdown(timeout_sec=1.0)
        node.destroy_node()
        context.try_shutdown()


def spin_seconds(ex, seconds):
    """Spin `ex` for `seconds` of wall time (`beam_observer.ros.runner.spin_for`, 0.2 s a call)."""
    from beam_observer.ros.runner import spin_for
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        spin_for(ex, 0.2)


def profile_node(name, seconds=6.0, modes=40, executor='events', warmup=3.0, out=None):
    """
    Profile one node of the 1 kHz pipeline in this process (pyinstrument), the others as processes.

    The node `name` runs here, spun by `executor` through `runner.spin_for`
    (the events executor calls the callbacks on this thread, so its C++
    time shows as the ``spin_until_future_complete`` frame's own time); the
    other two nodes run as the installed executables (`node_in_process`).
    The same parameters as `bench_pipeline_scaling.measure`.

    Returns
    -------
    str
        The pyinstrument call tree (library frames shown).

    """
    from pyinstrument import Profiler
    values = {'modes': modes, 'plant.modes': max(100, modes), 'diagnostics.period': 0.5,
              'use_sim_time': False, 'executor': executor}
    with node_in_process(name, values, executor, 'beam_profile_') as (_node, ex):
        spin_seconds(ex, warmup)
        profiler = Profiler(interval=0.0002)
        c0 = time.process_time()
        profiler.start()
        spin_seconds(ex, seconds)
        profiler.stop()
        cpu = (time.process_time() - c0) / seconds
        text = profiler.output_text(unicode=False, color=False, show_all=True)
        header = (f'{name}, {executor} executor, N = {modes}, 1 kHz, {seconds:g} s: '
                  f'{100 * cpu:.0f} % of a core (with the profiler), load '
                  f'{os.getloadavg()[0]:.1f}\n')
        if out:
            with open(out, 'w') as fh:
                fh.write(header + text)
        return header + text


def thread_cpu(pid):
    """Return ``{thread name: CPU seconds}`` of process `pid` (``/proc/PID/task``)."""
    out = {}
    tick = os.sysconf('SC_CLK_TCK')
    for tid in os.listdir(f'/proc/{pid}/task'):
        try:
            with open(f'/proc/{pid}/task/{tid}/stat') as fh:
                text = fh.read()
        except OSError:
            continue
        name = text[text.index('(') + 1:text.rindex(')')]
        fields = text.rsplit(')', 1)[1].split()
        name = 'main (executor, callbacks, take, publish)' if tid == str(pid) else name
        out[name] = out.get(name, 0.0) + (int(fields[11]) + int(fields[12])) / tick
    return out


def thread_split(executor='events', modes=40, window=5.0, startup=8.0):
    """
    CPU per thread of the three pipeline processes at 1 kHz (`thread_cpu` over `window` s).

    Returns
    -------
    dict
        ``{node: {thread name: fraction of one core}}`` and ``load``.

    """
    import tempfile

    from beam_observer.testing import node_executable, NodeProcess
    from ros_run import environment
    work = tempfile.mkdtemp(prefix='beam_threads_')
    env = environment(work)
    ros_args = ['-r', '__ns:=/beam', '-p', f'modes:={modes}',
                '-p', f'plant.modes:={max(100, modes)}', '-p', 'use_sim_time:=false',
                '-p', f'executor:={executor}']
    procs = {n: NodeProcess(node_executable(n), ros_args, env, os.path.join(work, f'{n}.log'))
             for n in NODES}
    try:
        time.sleep(startup)
        c0 = {n: thread_cpu(p.pid) for n, p in procs.items()}
        t0 = time.monotonic()
        time.sleep(window)
        c1 = {n: thread_cpu(p.pid) for n, p in procs.items()}
        dt = time.monotonic() - t0
        out = {n: {k: (v - c0[n].get(k, 0.0)) / dt for k, v in c1[n].items()} for n in NODES}
        out['load'] = os.getloadavg()[0]
        return out
    finally:
        for p in procs.values():
            p.stop()


def measure_dut(kind, rate, duration, params, executor):
    """One `ros_run.hotpath_run` segment at `rate`; the metrics of that segment."""
    from ros_run import hotpath_run, segment_metrics
    timer = None
    for p in params:
        if p.startswith('observer.rate='):
            timer = float(p.split('=', 1)[1])
    run = hotpath_run(kind, (rate,), duration, params=params, modes=40, executor=executor)
    m = segment_metrics(run, run['segments'][0], exact=kind == 'relay',
                        timer_rate=None if kind in ('relay', 'listener') else (timer or 1000.0))
    m['load'] = os.getloadavg()[0]
    return m


def _cases(window, quick):
    """Return the cases of one round: name -> function returning a result dict."""
    from bench_pipeline_scaling import measure
    dur = 1.0 if quick else 3.0
    sizes = (16,) if quick else (16, 160)
    cases = {}
    for ex in ('events', 'single'):
        cases[f'pipeline 40 {ex}'] = (lambda ex=ex: measure(40, window, executor=ex))
        for n in sizes:
            cases[f'pipeline {n} {ex}'] = (lambda n=n, ex=ex: measure(n, window, executor=ex))
    cases['talker'] = lambda: measure_talker(window)
    ten = ('observer.rate=10000.0', 'observer.reorder_window=0.0')
    for ex in ('events', 'single'):
        cases[f'10k {ex}'] = (lambda ex=ex: measure_dut('observer', 10000.0, dur, ten, ex))
    # the floors at 10 kHz: what bare rclpy takes here (no observer at all)
    for kind in ('relay', 'listener'):
        cases[f'10k {kind} events'] = (lambda kind=kind: measure_dut(
            kind, 10000.0, dur, (), 'events'))
    for ex in ('events', 'single'):
        cases[f'1k {ex}'] = (lambda ex=ex: measure_dut(
            'observer', 1000.0, dur, ('observer.reorder_window=0.0',), ex))
        cases[f'1k relay {ex}'] = (lambda ex=ex: measure_dut('relay', 1000.0, dur, (), ex))
    for ex in ('events', 'single'):
        cases[f'10k timer1k {ex}'] = (lambda ex=ex: measure_dut(
            'observer', 10000.0, dur, ('observer.reorder_window=0.0',), ex))
    cases['10k sample events'] = (lambda: measure_dut(
        'observer', 10000.0, dur, ('observer.publish=sample', 'observer.reorder_window=0.0'),
        'events'))
    sample = ('observer.publish=sample', 'observer.reorder_window=0.0')
    cases['latency observer'] = lambda: measure_dut('observer', 1000.0, dur, sample, 'events')
    cases['latency relay'] = lambda: measure_dut('relay', 1000.0, dur, (), 'events')
    return cases


def _spread(values, fmt):
    """``median [min - max]`` of `values` with `fmt`."""
    v = [x for x in values if x is not None and math.isfinite(x)]
    if not v:
        return Cell('n/a')
    med = float(np.median(v))
    text = fmt(med) if len(v) == 1 else f'{fmt(med)} [{fmt(min(v))} - {fmt(max(v))}]'
    return Cell(text, med)


def _floors(results):
    """``(kind, handled, cpu)`` medians of the bare 10 kHz relay and listener, if run."""
    out = []
    for kind in ('relay', 'listener'):
        key = f'10k {kind} events'
        if key in results[0]:
            out.append((kind, float(np.median([r[key]['handled'] for r in results])),
                        float(np.median([r[key]['cpu'][0] for r in results]))))
    return out


def _pct(x):
    return f'{100 * x:.0f} %'


def _ratio(x):
    return f'{x:.2f}x'


def _loads(values):
    return Cell(', '.join(f'{v:.1f}' for v in values), float(np.median(values)))


def run_defaults(quick, rounds, window, log, windows):
    """
    Return ``(rounds, window, log)`` of a run, the defaults filled in.

    `rounds`: 3, or 1 in `quick` mode; `window`: ``windows[quick]``
    (seconds); `log`: standard error.
    """
    return (rounds or (1 if quick else 3), window or windows[bool(quick)],
            sys.stderr if log is None else log)


def run_options(parser):
    """Add ``--rounds``, ``--window`` and ``--quick`` (of `run`) to `parser`; return it."""
    parser.add_argument('--rounds', type=int)
    parser.add_argument('--window', type=float)
    parser.add_argument('--quick', action='store_true')
    return parser


def load_note(load0):
    """Return the note on the load average: `load0` (``os.getloadavg()`` at the start), now."""
    return ('Load average (1, 5, 15 min) at the start: '
            + ', '.join(f'{v:.2f}' for v in load0) + '; at the end: '
            + ', '.join(f'{v:.2f}' for v in os.getloadavg())
            + f'; {os.cpu_count()} cores shared with other sessions.')


def run_round(cases, rnd, log=None, again=()):
    """
    Run the `cases` (name -> function) of round `rnd` (from 0), reversed in every odd round.

    Each case is said on `log` (if given) with the load average before it
    starts; a case that raises one of the exceptions `again` is said on
    `log` and measured once more, so one loss does not end the run.

    Returns
    -------
    out : dict
        Name -> what its function returned.
    order : list
        The names in the order they ran.

    """
    order = list(cases) if rnd % 2 == 0 else list(cases)[::-1]
    out = {}
    for name in order:
        if log is not None:
            print(f'  round {rnd + 1}: {name} (load {os.getloadavg()[0]:.1f})', file=log,
                  flush=True)
        try:
            out[name] = cases[name]()
        except again as err:
            print(f'  round {rnd + 1}: {name}: {err}; measuring it again', file=log, flush=True)
            out[name] = cases[name]()
    return out, order


def measure_rounds(rounds, window, quick, log=None):
    """Run every case `rounds` times (order reversed every other round)."""
    from ros_run import LostRecord      # here: the bare talker's process must not load it
    # one case's process left no record (seen once in a 3-round make bench run: a 10 kHz
    # node under test not stopped within its SIGINT timeout): that case is measured again
    return [run_round(_cases(window, quick), rnd, log, again=(LostRecord,))[0]
            for rnd in range(rounds)]


def tables_and_goals(results, quick):
    """Turn the rounds of `measure_rounds` into tables and goal verdicts."""
    rounds = len(results)
    per_node = Table(['node', 'CPU events', 'CPU single', 'events / single',
                      'events / bare talker', 'rate events (per s)', 'rate single',
                      'CPU per event: events / single', 'CPU per event: events / talker',
                      'load (per round)'],
                     caption='CPU per node at 1 kHz, N = 40, in % of one core: median over '
                             f'{rounds} round(s) [min - max]; ratios within each round; '
                             'rate: plant steps, observer samples folded in, monitor '
                             'matches, talker messages received, per wall second:')
    node_ratios = {}
    for node in NODES:
        ev = [r['pipeline 40 events'][node]['cpu'] for r in results]
        si = [r['pipeline 40 single'][node]['cpu'] for r in results]
        tk = [r['talker']['cpu'] for r in results]
        rs = [e / s for e, s in zip(ev, si)]
        rt = [e / t for e, t in zip(ev, tk)]
        node_ratios[node] = (float(np.median(rs)), float(np.median(rt)))
        per = [[r[k][node]['cpu'] / r[k][node]['rate'] if r[k][node]['rate'] > 0 else math.nan
                for k in ('pipeline 40 events', 'pipeline 40 single')] for r in results]
        tk_per = [r['talker']['cpu'] / max(r['talker']['rate'], 1.0) for r in results]
        per_s = [e / s for e, s in per]
        per_t = [e / t for (e, _), t in zip(per, tk_per)]
        per_node.add(node, _spread(ev, _pct), _spread(si, _pct), _spread(rs, _ratio),
                     _spread(rt, _ratio),
                     _spread([r['pipeline 40 events'][node]['rate'] for r in results],
                             lambda x: f'{x:.0f}'),
                     _spread([r['pipeline 40 single'][node]['rate'] for r in results],
                             lambda x: f'{x:.0f}'),
                     _spread(per_s, _ratio), _spread(per_t, _ratio),
                     _loads([r['pipeline 40 events']['load'] for r in results]))
    per_node.add('bare talker (tutorial)', _spread([r['talker']['cpu'] for r in results], _pct),
                 Cell('-'), Cell('-'), Cell('1x'),
                 _spread([r['talker']['rate'] for r in results], lambda x: f'{x:.0f}'),
                 Cell('-'), Cell('-'), Cell('1x'), _loads([r['talker']['load'] for r in results]))

    ten = Table(['executor', 'samples sent per s', 'handled', 'missed timer periods (10 kHz)',
                 'CPU observer', 'load (per round)'],
                caption='The observer node at 10 kHz of samples, N = 40 (`observer.rate` 10000, '
                        '`reorder_window` 0, a dedicated publisher), median [min - max]:')
    for ex in ('events', 'single', 'timer1k events', 'timer1k single', 'sample events',
               'relay events', 'listener events'):
        if f'10k {ex}' not in results[0]:
            continue
        ms = [r[f'10k {ex}'] for r in results]
        label = {'events': 'events, `observer.rate` 10000',
                 'single': 'single, `observer.rate` 10000',
                 'timer1k events': 'events, `observer.rate` 1000 (ten samples per tick)',
                 'timer1k single': 'single, `observer.rate` 1000 (ten samples per tick)',
                 'sample events': 'events, `observer.publish: sample`, `observer.rate` 1000 '
                                  '(missed: of its 1 kHz periods)',
                 'relay events': 'floor: the bare relay, events (one estimate-sized '
                                 'publish per sample, no observer, no timer)',
                 'listener events': 'floor: a bare listener, events (takes each sample, '
                                    'publishes nothing, no timer)'}[ex]
        ten.add(label, _spread([m['sent_rate'] for m in ms], lambda x: f'{x:.0f}'),
                _spread([m['handled'] for m in ms], lambda x: f'{100 * x:.1f} %'),
                _spread([m['missed'] for m in ms], lambda x: f'{100 * x:.2f} %'),
                _spread([m['cpu'][0] for m in ms], _pct), _loads([m['load'] for m in ms]))

    lat = Table(['node (events executor, 1 kHz)', 'p50', 'p99', 'p99 / relay p99', 'handled',
                 'CPU node', 'load (per round)'],
                caption="Latency from a sample's publish to the estimate that includes it, "
                        '`observer.publish: sample`, `reorder_window` 0, against the bare relay '
                        'on the same executor, median [min - max]:')
    lat_ratio = [r['latency observer']['p99'] / r['latency relay']['p99'] for r in results]
    for key, label in (('latency observer', 'observer node, publish: sample'),
                       ('latency relay', 'bare relay')):
        ms = [r[key] for r in results]
        lat.add(label, _spread([m['p50'] * 1e6 for m in ms], lambda x: f'{x:.0f} us'),
                _spread([m['p99'] * 1e6 for m in ms], lambda x: f'{x:.0f} us'),
                _spread(lat_ratio, _ratio) if key == 'latency observer' else Cell('1x'),
                _spread([m['handled'] for m in ms], lambda x: f'{100 * x:.1f} %'),
                _spread([m['cpu'][0] for m in ms], _pct), _loads([m['load'] for m in ms]))

    split = Table(['node at 1 kHz, N = 40 (samples from a dedicated publisher)', 'executor',
                   'CPU node', 'of which its callbacks', 'the rest (executor, take, '
                   'deserialise, publish, DDS threads)', 'CPU per sample', 'load (per round)'],
                  caption='Where the time goes: the observer node (`publish: timer`, '
                          '`reorder_window` 0) and the bare relay, each under both executors; '
                          '"callbacks": the thread CPU time inside the callbacks of the node '
                          '(`ros_procs.py`), median [min - max]:')
    for kind, label in (('1k', 'observer node'), ('1k relay', 'bare relay')):
        for ex in ('events', 'single'):
            ms = [r[f'{kind} {ex}'] for r in results]
            split.add(label, ex, _spread([m['cpu'][0] for m in ms], _pct),
                      _spread([m['callbacks'] for m in ms], _pct),
                      _spread([m['cpu'][0] - m['callbacks'] for m in ms], _pct),
                      _spread([m['cpu'][0] / max(m['handled_rate'], 1.0) * 1e6 for m in ms],
                              lambda x: f'{x:.0f} us'),
                      _loads([m['load'] for m in ms]))

    pipe = Table(['N', 'total CPU events', 'total CPU single', 'events / single',
                  'plant / observer / monitor (events)', 'slowest rate events (per s)',
                  'load (per round)'],
                 caption='The whole pipeline at 1 kHz (three processes), total CPU in cores '
                         '(100 % = one core), median [min - max]:')
    sizes = sorted({int(k.split()[1]) for k in results[0] if k.startswith('pipeline')})
    totals = {}
    for n in sizes:
        ev = [sum(r[f'pipeline {n} events'][k]['cpu'] for k in NODES) for r in results]
        si = [sum(r[f'pipeline {n} single'][k]['cpu'] for k in NODES) for r in results]
        totals[n] = float(np.median(ev))
        parts = ' / '.join(
            _pct(float(np.median([r[f'pipeline {n} events'][k]['cpu'] for r in results])))
            for k in NODES)
        slow = [min(r[f'pipeline {n} events'][k]['rate'] for k in NODES[:2]) for r in results]
        pipe.add(str(n), _spread(ev, _pct), _spread(si, _pct),
                 _spread([e / s for e, s in zip(ev, si)], _ratio), Cell(parts),
                 _spread(slow, lambda x: f'{x:.0f}'),
                 _loads([r[f'pipeline {n} events']['load'] for r in results]))

    goals = []
    if quick:
        goals.append(Goal('quick mode: no verdicts', None))
    else:
        worst_single = max(v[0] for v in node_ratios.values())
        worst_talker = max(v[1] for v in node_ratios.values())
        goals.append(Goal(
            'CPU per node at 1 kHz, N = 40: at most 0.5x the same node under '
            'SingleThreadedExecutor', worst_single <= 0.5,
            'events / single: ' + ', '.join(f'{n} {v[0]:.2f}x' for n, v in node_ratios.items())))
        goals.append(Goal(
            'CPU per node at 1 kHz, N = 40: at most 0.6x a bare rclpy talker', worst_talker <= 0.6,
            'events / talker: ' + ', '.join(f'{n} {v[1]:.2f}x' for n, v in node_ratios.items())))
        verdicts = []
        for key, label in (('10k events', 'timer 10 kHz'), ('10k timer1k events', 'timer 1 kHz'),
                           ('10k sample events', 'publish: sample')):
            if key in results[0]:
                missed = float(np.median([r[key]['missed'] for r in results]))
                handled = float(np.median([r[key]['handled'] for r in results]))
                verdicts.append((label, missed, handled))
        goals.append(Goal(
            'the observer node sustains 10 kHz of samples at N = 40 with under 1 % missed '
            'periods', any(m < 0.01 and h >= 0.99 for _, m, h in verdicts),
            'events, median: ' + '; '.join(f'{label}: {100 * m:.2f} % missed, {100 * h:.1f} % '
                                           'handled' for label, m, h in verdicts)
            + ''.join(f'; floor, bare {kind}: {100 * h:.1f} % handled at {100 * c:.0f} % CPU'
                      for kind, h, c in _floors(results))))
        ratio = float(np.median(lat_ratio))
        goals.append(Goal(
            '`observer.publish: sample`: p99 latency at most 1.2x a bare relay on the same '
            'executor', ratio <= 1.2, f'{ratio:.2f}x (median of the rounds)'))
        goals.append(Goal(
            'the whole pipeline at 1 kHz: at most 0.5 of one core at N = 16 and N = 160',
            all(totals[n] <= 0.5 for n in (16, 160) if n in totals),
            ', '.join(f'N = {n}: {100 * t:.0f} %' for n, t in totals.items())))
    return [per_node, ten, lat, split, pipe], goals


def run(quick=False, rounds=None, window=None, log=None):
    """
    Run the benchmark.

    Parameters
    ----------
    quick : bool
        One round, short windows, N = 16 and 40 only, no verdicts.
    rounds : int, optional
        Rounds (default 3; 1 in quick mode).
    window : float, optional
        Seconds measured per pipeline case (default 5; 1.5 in quick mode).
    log : file, optional
        Progress lines (default stderr: a full run takes about 10 min).

    Returns
    -------
    Section

    """
    start = time.perf_counter()
    rounds, window, log = run_defaults(quick, rounds, window, log, (5.0, 1.5))
    load0 = os.getloadavg()
    results = measure_rounds(rounds, window, quick, log)
    tables, goals = tables_and_goals(results, quick)
    notes = [__doc__.split('\n\n', 1)[1].strip(), load_note(load0)]
    section = Section(NAME, TITLE, tables=tables, goals=goals, notes=notes)
    section.seconds = time.perf_counter() - start
    return section


def main(argv=None):
    """Command line (see the module docstring)."""
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ['talker']:
        return talker_main(argv[1:])
    if argv[:1] == ['threads']:
        # threads [EXECUTOR]: CPU per thread of the 1 kHz pipeline, N = 40
        split = thread_split(argv[1] if len(argv) > 1 else 'events')
        print(f"load {split.pop('load'):.1f}")
        for node, threads in split.items():
            total = sum(threads.values())
            print(f'{node}: {100 * total:.1f} % of a core: ' + ', '.join(
                f'{k} {100 * v:.1f} %' for k, v in sorted(threads.items(), key=lambda kv: -kv[1])
                if v >= 0.002))
        return 0
    if argv[:1] == ['profile']:
        # profile NODE [EXECUTOR [SECONDS]]: a call tree of one node at 1 kHz, N = 40
        name = argv[1]
        executor = argv[2] if len(argv) > 2 else 'events'
        seconds = float(argv[3]) if len(argv) > 3 else 6.0
        print(profile_node(name, seconds=seconds, executor=executor))
        return 0
    parser = run_options(argparse.ArgumentParser(description=__doc__.splitlines()[1]))
    args = parser.parse_args(argv)
    section = run(args.quick, args.rounds, args.window, log=sys.stderr)
    print(section.markdown())
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
