"""
Issue 22, the per-node goals: CPU per node against the previous main and a bare talker.

Usage::

    .venv/bin/python bench/bench_node_cpu.py [--old-tree /tmp/oldmain] [--old-rev aeda403]
                                             [--rounds 3] [--window 6] [--publish sample]
    .venv/bin/python bench/bench_node_cpu.py split NODE [SECONDS]
    .venv/bin/python bench/bench_node_cpu.py levers [ROUNDS]

Not a ``run.py`` row: it needs a checkout of the previous revision (made
with ``git worktree add --detach OLD_TREE OLD_REV`` if ``--old-tree`` does
not exist), and its results go into ``RESULTS_MANUAL.md``.  It still has
``NAME``, ``TITLE`` and ``run()`` for `run.py`.

Four cases per round, each as separate processes on a private domain on
the wall clock:

- **new**: ``plant_node``, ``observer_node`` and ``monitor_node`` of this
  checkout (``modes`` 40, ``plant.modes`` 100, plant and observer at 1 kHz,
  ``diagnostics.period`` 0.5 s, each node's default executor);
- **old**: the same three nodes, same parameters, of the previous revision:
  the same Python (this venv's packages) with ``PYTHONPATH`` set to the old
  checkout, so ``beam_observer`` is imported from there; every node prints
  the file it imported ``beam_observer`` from and the run fails if that is
  not the old checkout (resp. this one for **new**).  Both are started the
  same way: ``python -P -c`` calling ``beam_observer.entry.<node>()``, what
  the console scripts call (``-P``: no current directory on ``sys.path``,
  which would shadow ``PYTHONPATH``);
- **talker**: the bare tutorial talker of ``executor_cpu.py`` (``rclpy.spin``,
  i.e. a ``SingleThreadedExecutor``, one 1 kHz timer building and publishing
  a typed ``JointState`` with 40 names), with one subscriber (this process);
- **floor**: this checkout's ``plant_node`` with the bare observer and
  monitor of ``floor_nodes.py`` (the same topics and QoS, raw takes, empty
  callbacks, the observer's 1 kHz timer publishing a pre-encoded estimate):
  the least rclpy and Fast DDS charge for the two nodes' wire work; a node's
  CPU per event less its floor's is what the package's own code costs.

``levers``: the four observer-shaped floors of ``floor_nodes.LEVERS`` side
by side beside one plant (with and without the ``inputs`` take, the estimate
from the 1 kHz timer or on each output), each on its own ``estimate_*``
topic into one sink: what merging ``inputs`` into ``outputs`` or dropping the
per-sample timer event would save at most, against the floor of today's
interface, in the same run.

CPU per process is user + system time from ``/proc/PID/stat`` over the
window divided by the wall time; rates from the nodes' ``/diagnostics``
counters (plant steps, observer samples folded in, monitor matches; talker
messages received).  The order of the cases is reversed every other round
and every ratio is taken within one round; the tables show the median over
the rounds [min - max] and the 1-minute load average at each case.
"""

import argparse
import math
import os
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
if HERE not in sys.path:
    sys.path.insert(0, HERE)

import beam_observer.blas  # noqa: E402,F401  (first: one BLAS thread)
from executor_cpu import (_loads, _pct, _ratio, _spread, load_note,  # noqa: E402  (its cells)
                          run_defaults, run_options)
from harness import Cell, Goal, REPO, Section, Table  # noqa: E402
import numpy as np  # noqa: E402

NAME = 'node_cpu'
TITLE = 'issue 22. CPU per node at 1 kHz against the previous main and a bare talker'
NODES = ('plant_node', 'observer_node', 'monitor_node')
OLD_REV = 'aeda403'
OLD_TREE = '/tmp/oldmain'
RATE = 1000.0
HELD = 0.95       # a node "holds 1 kHz" at this share of it
# The venv's editable install of this checkout adds a finder after sys.path's: it would
# serve a module missing from the old checkout from this one; dropped, so nothing mixes.
ISOLATE = ('import sys; sys.meta_path[:] = [f for f in sys.meta_path if "Editable" not in '
           'getattr(f, "__name__", type(f).__name__)]; ')
LAUNCH = (ISOLATE + 'import beam_observer, beam_observer.entry as e; '
          'print("beam_observer from", beam_observer.__file__, flush=True); '
          'sys.exit(e.{node}())')


def revision(tree):
    """Return ``git rev-parse --short HEAD`` of `tree` (``'?'`` if that fails)."""
    try:
        return subprocess.run(['git', '-C', tree, 'rev-parse', '--short', 'HEAD'],
                              capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return '?'


def ensure_tree(tree, rev):
    """Make `tree` a detached worktree of `rev` unless it exists; return its revision."""
    if not os.path.isdir(os.path.join(tree, 'beam_observer')):
        subprocess.run(['git', '-C', REPO, 'worktree', 'add', '--detach', tree, rev], check=True)
    return revision(tree)


def measure_pipeline(tree, window, modes=40, warmup=1.0, publish='timer'):
    """
    Run plant, observer and monitor of checkout `tree`; return CPU and rate per node.

    `publish` is the observer's ``observer.publish`` (``timer``, the default, or
    ``sample``).

    Returns
    -------
    dict
        Per node ``cpu`` (fraction of one core), ``rate`` (counter per wall
        second), ``imported`` (the ``beam_observer/__init__.py`` it ran);
        ``load`` (1-minute load average at the end) and ``other`` (cores used
        meanwhile by every other process, from ``/proc/stat``).

    """
    from bench_pipeline_scaling import _rate, Listener, measure_window
    from beam_observer.testing import Process
    from ros_run import environment
    work = tempfile.mkdtemp(prefix='beam_nodecpu_')
    env = environment(work)
    env['PYTHONPATH'] = tree + (os.pathsep + env['PYTHONPATH'] if env.get('PYTHONPATH') else '')
    ros_args = ['--ros-args', '-r', '__ns:=/beam', '-p', f'modes:={modes}',
                '-p', f'plant.modes:={max(100, modes)}', '-p', 'diagnostics.period:=0.5',
                '-p', 'use_sim_time:=false', '-p', f'observer.publish:={publish}']
    procs = {}
    listener = Listener(int(env['ROS_DOMAIN_ID']))
    try:
        for name in ('observer_node', 'monitor_node', 'plant_node'):
            argv = [sys.executable, '-P', '-c', LAUNCH.format(node=name), *ros_args]
            procs[name] = Process(argv, env, os.path.join(work, f'{name}.log'))
        ok = listener.spin_for(60.0, lambda: all(len(listener.records[n]) >= 2 for n in NODES))
        if not ok:
            logs = '\n'.join(p.output()[-1500:] for p in procs.values())
            raise RuntimeError(f'pipeline of {tree} did not report:\n{logs}')
        imported = {}
        for name, proc in procs.items():
            line = [ln for ln in proc.output().splitlines() if ln.startswith('beam_observer from')]
            path = line[0].split(' ', 2)[2] if line else '?'
            if not os.path.realpath(path).startswith(os.path.realpath(tree) + os.sep):
                raise RuntimeError(f'{name} imported beam_observer from {path}, not from {tree}')
            imported[name] = path
        t0, t1, cpu, other = measure_window(listener, procs, window, warmup)
        out = {'load': os.getloadavg()[0], 'other': other}
        for n in NODES:
            out[n] = {'cpu': cpu[n], 'rate': _rate(listener.records[n], t0, t1),
                      'imported': imported[n]}
        return out
    finally:
        for p in procs.values():
            p.stop()
        listener.close()


def measure_floor(window, modes=40, warmup=1.0):
    """
    Run this checkout's plant with the bare floor observer and monitor (`floor_nodes`).

    Returns
    -------
    dict
        As `measure_pipeline`; the floor nodes report no counters, so their
        ``rate`` is the plant's steps per second (one sample each per step).

    """
    from bench_pipeline_scaling import _rate, Listener, measure_window
    from beam_observer.testing import Process
    from ros_run import environment
    work = tempfile.mkdtemp(prefix='beam_nodefloor_')
    env = environment(work)
    env['PYTHONPATH'] = REPO + (os.pathsep + env['PYTHONPATH'] if env.get('PYTHONPATH') else '')
    procs = {}
    listener = Listener(int(env['ROS_DOMAIN_ID']))
    try:
        for name, kind in (('observer_node', 'observer'), ('monitor_node', 'monitor')):
            argv = [sys.executable, os.path.join(HERE, 'floor_nodes.py'), kind,
                    '--ros-args', '-r', '__ns:=/beam']
            procs[name] = Process(argv, env, os.path.join(work, f'floor_{kind}.log'))
        argv = [sys.executable, '-P', '-c', LAUNCH.format(node='plant_node'), '--ros-args',
                '-r', '__ns:=/beam', '-p', f'modes:={modes}', '-p',
                f'plant.modes:={max(100, modes)}', '-p', 'diagnostics.period:=0.5',
                '-p', 'use_sim_time:=false']
        procs['plant_node'] = Process(argv, env, os.path.join(work, 'plant_node.log'))
        if not listener.spin_for(60.0, lambda: len(listener.records['plant_node']) >= 2):
            logs = '\n'.join(p.output()[-1500:] for p in procs.values())
            raise RuntimeError(f'the floor case did not start:\n{logs}')
        t0, t1, cpu, other = measure_window(listener, procs, window, warmup)
        rate = _rate(listener.records['plant_node'], t0, t1)
        out = {'load': os.getloadavg()[0], 'other': other}
        for n in NODES:
            out[n] = {'cpu': cpu[n], 'rate': rate, 'imported': '-'}
        return out
    finally:
        for p in procs.values():
            p.stop()
        listener.close()


def measure_rounds(rounds, window, old_tree, log=None, floor=True, publish='timer'):
    """Run old, new, talker (and floor) `rounds` times, the order reversed every other round."""
    from executor_cpu import measure_talker, run_round
    cases = {'old': lambda: measure_pipeline(old_tree, window, publish=publish),   # then reversed
             'new': lambda: measure_pipeline(REPO, window, publish=publish),
             'talker': lambda: measure_talker(window)}
    if floor:
        cases['floor'] = lambda: measure_floor(window)
    results = []
    for rnd in range(rounds):
        out, order = run_round(cases, rnd, log)
        out['order'] = order
        results.append(out)
    return results


def _us(x):
    return f'{1e6 * x:.0f} us'


def events(result, node):
    """
    Events per wall second that `node` handled in one case's `result`.

    Plant: steps; observer: samples folded in; monitor: the plant's steps
    (it takes one ``true_state`` per step and one ``estimate`` per observer
    tick; its own counter, matches, drops when it is starved of CPU and
    pairs late, so it would count the same work as fewer events).
    """
    return result['plant_node' if node == 'monitor_node' else node]['rate']


def tables_and_goals(results):
    """Turn the rounds into the per-node and pipeline tables and the goal verdicts."""
    rounds = len(results)
    per_node = Table(
        ['node', 'CPU new', 'CPU old', 'new / old', 'new / talker', 'rate new / old (per s)',
         'CPU per event new', 'CPU per event: new / old', 'CPU per event: new / talker',
         'load new; old (per round)'],
        caption=f'CPU per node at 1 kHz, N = 40, plant 100 modes, in % of one core: median '
                f'over {rounds} round(s) [min - max], ratios within each round; rate: plant '
                'steps, observer samples folded in, monitor matches, talker messages '
                'received, per wall second; CPU per event = CPU / events per s, '
                "the monitor's events being the plant's steps (see `events`):")
    verdict = {}
    tk = [r['talker']['cpu'] for r in results]
    tk_per = [r['talker']['cpu'] / max(r['talker']['rate'], 1.0) for r in results]
    for node in NODES:
        new = [r['new'][node]['cpu'] for r in results]
        old = [r['old'][node]['cpu'] for r in results]
        per_new = [r['new'][node]['cpu'] / events(r['new'], node)
                   if events(r['new'], node) > 0 else math.nan for r in results]
        per_old = [r['old'][node]['cpu'] / events(r['old'], node)
                   if events(r['old'], node) > 0 else math.nan for r in results]
        r_old = [a / b for a, b in zip(new, old)]
        r_tk = [a / b for a, b in zip(new, tk)]
        verdict[node] = (float(np.median(r_old)), float(np.median(r_tk)),
                         float(np.nanmedian([a / b for a, b in zip(per_new, per_old)])),
                         float(np.nanmedian([a / b for a, b in zip(per_new, tk_per)])))
        rates = ', '.join(f"{r['new'][node]['rate']:.0f} / {r['old'][node]['rate']:.0f}"
                          for r in results)
        per_node.add(node.replace('_node', ''), _spread(new, _pct), _spread(old, _pct),
                     _spread(r_old, _ratio), _spread(r_tk, _ratio), Cell(rates),
                     _spread(per_new, _us), _spread([a / b for a, b in zip(per_new, per_old)],
                                                    _ratio),
                     _spread([a / b for a, b in zip(per_new, tk_per)], _ratio),
                     Cell('; '.join(f"{r['new']['load']:.1f}, {r['old']['load']:.1f}"
                                    for r in results)))
    per_node.add('bare talker', _spread(tk, _pct), '-', '-', '1x',
                 Cell(', '.join(f"{r['talker']['rate']:.0f}" for r in results)),
                 _spread(tk_per, _us), '-', '1x', _loads([r['talker']['load'] for r in results]))
    pipe = Table(['code', 'total CPU (cores)', 'plant / observer / monitor',
                  'at 1 kHz from the CPU per event (cores)', 'other processes (cores)',
                  'load (per round)'],
                 caption='The three-node pipeline at 1 kHz, total CPU of the three processes, '
                         'median [min - max]:')
    totals, per_event_total = {}, {}
    for case in ('new', 'old'):
        tot = [sum(r[case][n]['cpu'] for n in NODES) for r in results]
        totals[case] = float(np.median(tot))
        # at 1 kHz: one event of each node per period
        ext = [sum(r[case][n]['cpu'] / events(r[case], n) * RATE if events(r[case], n) > 0
                   else math.nan for n in NODES) for r in results]
        per_event_total[case] = float(np.nanmedian(ext))
        parts = ' / '.join(_pct(float(np.median([r[case][n]['cpu'] for r in results])))
                           for n in NODES)
        pipe.add(case, _spread(tot, lambda x: f'{x:.2f}'), parts,
                 _spread(ext, lambda x: f'{x:.2f}'),
                 _spread([r[case]['other'] for r in results], lambda x: f'{x:.2f}'),
                 _loads([r[case]['load'] for r in results]))
    pipe.add('new / old', _spread([sum(r['new'][n]['cpu'] for n in NODES)
                                   / sum(r['old'][n]['cpu'] for n in NODES) for r in results],
                                  _ratio), '', '', '', '')
    held = all(r[c][n]['rate'] >= HELD * RATE for r in results for c in ('new', 'old')
               for n in NODES[:2]) and all(r['talker']['rate'] >= HELD * RATE for r in results)
    basis = ('CPU per wall second (every plant, observer and the talker held 1 kHz)' if held
             else 'CPU per event (plant, observer or talker below '
             f'{HELD * RATE:.0f} per s in some round: the machine could not give them '
             'the time, so CPU per second measures the scheduler share, not the code)')
    i_old, i_tk = (0, 1) if held else (2, 3)
    pipe_new = totals['new'] if held else per_event_total['new']
    goals = [
        Goal('each node at most 0.7x the same node on the previous main',
             all(v[i_old] <= 0.7 for v in verdict.values()),
             f'On {basis}. New / old per second: '
             + ', '.join(f'{n} {v[0]:.2f}x' for n, v in verdict.items())
             + '; per event: ' + ', '.join(f'{n} {v[2]:.2f}x' for n, v in verdict.items())),
        Goal('each node at most 0.6x a bare rclpy talker at 1 kHz',
             all(v[i_tk] <= 0.6 for v in verdict.values()),
             'New / talker per second: '
             + ', '.join(f'{n} {v[1]:.2f}x' for n, v in verdict.items())
             + '; per event: ' + ', '.join(f'{n} {v[3]:.2f}x' for n, v in verdict.items())),
        Goal('the three-node pipeline at 1 kHz at most 0.7 of a core', pipe_new <= 0.7,
             f"new {totals['new']:.2f} cores measured (old {totals['old']:.2f}); at 1 kHz "
             f"from the CPU per event: new {per_event_total['new']:.2f} "
             f"(old {per_event_total['old']:.2f})")]
    tables = [per_node, pipe]
    if all('floor' in r for r in results):
        tables.append(floor_table(results, tk_per))
    return tables, goals


def floor_table(results, tk_per):
    """
    Tabulate the observer and the monitor against their rclpy floors (`floor_nodes`), per event.

    The floor case runs the same plant; its observer and monitor do only the
    takes, the timer and the publish.  Per round: the node's CPU per event,
    its floor's, the difference (the package's own code per sample), the
    floor against the talker, and what the 0.6x-talker goal leaves for the
    package's code above the floor (0.6 x talker - floor).
    """
    table = Table(['node', 'CPU per event: node (new)', 'floor', 'node / floor',
                   "node - floor (the package's code)", 'floor / talker',
                   'left by the 0.6x-talker goal above the floor', 'load floor (per round)'],
                  caption='Observer and monitor against a bare rclpy node with the same topics '
                          '(`floor_nodes.py`, beside the same plant in its own case), CPU per '
                          "event (the plant's steps), median [min - max]:")
    for node in NODES[1:]:
        new = [r['new'][node]['cpu'] / events(r['new'], node) for r in results]
        floor = [r['floor'][node]['cpu'] / r['floor'][node]['rate'] for r in results]
        table.add(node.replace('_node', ''), _spread(new, _us), _spread(floor, _us),
                  _spread([a / b for a, b in zip(new, floor)], _ratio),
                  _spread([a - b for a, b in zip(new, floor)], _us),
                  _spread([a / b for a, b in zip(floor, tk_per)], _ratio),
                  _spread([0.6 * t - b for t, b in zip(tk_per, floor)], _us),
                  _loads([r['floor']['load'] for r in results]))
    return table


def run(quick=False, rounds=None, window=None, old_tree=OLD_TREE, old_rev=OLD_REV, log=None,
        publish='timer'):
    """
    Run the benchmark.

    Parameters
    ----------
    quick : bool
        One round, a 2 s window, no verdicts.
    rounds : int, optional
        Rounds (default 3; 1 in quick mode).
    window : float, optional
        Seconds measured per case (default 6).
    old_tree, old_rev : str
        Checkout of the previous main, made from `old_rev` if missing.
    log : file, optional
        Progress lines (default stderr).
    publish : {'timer', 'sample'}
        The observer's ``observer.publish`` in both pipelines (the goals are
        stated for the default, ``timer``).

    Returns
    -------
    Section

    """
    start = time.perf_counter()
    rounds, window, log = run_defaults(quick, rounds, window, log, (6.0, 2.0))
    old = ensure_tree(old_tree, old_rev)
    load0 = os.getloadavg()
    results = measure_rounds(rounds, window, old_tree, log, publish=publish)
    tables, goals = tables_and_goals(results)
    if quick:
        goals = [Goal('quick mode: no verdicts', None)]
    notes = [__doc__.split('\n\n', 1)[1].strip(),
             f'New: {revision(REPO)} (with uncommitted changes if any), {REPO}; old: {old}, '
             f'{old_tree}; observer.publish: {publish}; order per round: '
             + '; '.join(' -> '.join(r['order']) for r in results) + '.', load_note(load0)]
    section = Section(NAME, TITLE, tables=tables, goals=goals, notes=notes)
    section.seconds = time.perf_counter() - start
    return section


class Clock:
    """CPU time of this thread (``time.thread_time``) inside wrapped functions, by label."""

    def __init__(self):
        """Start with no labels."""
        self.seconds = {}
        self.calls = {}

    def wrap(self, owner, name, label):
        """Replace ``owner.name`` by a timed copy (signature kept for rclpy's inspection)."""
        import functools
        func = getattr(owner, name)
        clock, seconds, calls = time.thread_time, self.seconds, self.calls
        seconds.setdefault(label, 0.0)
        calls.setdefault(label, 0)

        @functools.wraps(func)
        def timed(*args, **kwargs):
            start = clock()
            try:
                return func(*args, **kwargs)
            finally:
                seconds[label] += clock() - start
                calls[label] += 1
        setattr(owner, name, timed)


def cpu_split(node, seconds=8.0, modes=40, warmup=3.0):
    """
    Split one node's CPU at 1 kHz: its callbacks, their publishes and decodes, the rest.

    The node of this checkout runs in this process on the events executor
    (`beam_observer.ros.runner.spin_for`), the other two of the pipeline as
    the installed executables, parameters as in `measure_pipeline`.  Its
    ``on_*`` callbacks, ``rclpy`` ``Publisher.publish`` and the codec's
    ``JointStateReader.__call__`` are wrapped with ``time.thread_time``
    (a fraction of a microsecond per call), so the parts are CPU time of
    the spinning thread, unaffected by the time it waits for a core.  With
    ``PYTHONPATH`` pointing at the previous main (and ``python -P``), the
    same split of its node (its partners, the installed executables, then
    run the old code too).

    Returns
    -------
    dict
        Fractions of one core: ``process`` (all threads), ``thread`` (the
        spinning thread), ``callbacks``, ``publish``, ``decode``, one entry
        per callback, ``outside`` (thread less callbacks: the executor's
        wait, take and dispatch); ``rate`` of the node's events and ``load``;
        ``per_call`` (s per call) and ``calls`` (per s) of each wrapped function.

    """
    import rclpy.publisher
    from executor_cpu import node_in_process, profiled_class, spin_seconds
    values = {'modes': modes, 'plant.modes': max(100, modes), 'diagnostics.period': 0.5,
              'use_sim_time': False}
    cls = profiled_class(node)
    clock = Clock()
    callbacks = [n for n in vars(cls) if n.startswith('on_') and callable(getattr(cls, n))]
    for name in callbacks:
        clock.wrap(cls, name, name)
    clock.wrap(rclpy.publisher.Publisher, 'publish', 'publish')
    try:
        from beam_observer.recorded.cdr import JointStateReader
    except ImportError:         # the previous main (``PYTHONPATH``): no codec
        JointStateReader = None
    if JointStateReader is not None:
        clock.wrap(JointStateReader, '__call__', 'decode')
    with node_in_process(node, values, 'events', 'beam_split_') as (instance, ex):

        def count():
            if node == 'observer_node':
                return instance.estimator.processed
            if node == 'plant_node':
                return instance.step_index
            return instance.matches
        spin_seconds(ex, warmup)
        s0, c0, n0 = dict(clock.seconds), dict(clock.calls), count()
        p0, t0, w0 = time.process_time(), time.thread_time(), time.monotonic()
        spin_seconds(ex, seconds)
        wall = time.monotonic() - w0
        out = {k: (clock.seconds[k] - s0[k]) / wall for k in clock.seconds}
        out['callbacks'] = sum(out[k] for k in callbacks)
        out['process'] = (time.process_time() - p0) / wall
        out['thread'] = (time.thread_time() - t0) / wall
        out['outside'] = out['thread'] - out['callbacks']
        out['rate'] = (count() - n0) / wall
        out['load'] = os.getloadavg()[0]
        out['per_call'] = {k: (clock.seconds[k] - s0[k]) / max(clock.calls[k] - c0[k], 1)
                           for k in clock.seconds if clock.calls[k] > c0[k]}
        out['calls'] = {k: (clock.calls[k] - c0[k]) / wall for k in clock.seconds}
        return out


def measure_levers(window=6.0, rounds=3, warmup=1.0, log=None):
    """
    Run the observer-shaped floors of `floor_nodes.LEVERS` side by side beside one plant.

    Each variant subscribes the plant's topics (``inputs`` or not) and
    publishes one estimate per sample (from a 1 kHz timer or on each output)
    on ``estimate_<variant>``, all of them taken by one ``sink``.  Per round:
    each variant's CPU per plant step.

    Returns
    -------
    list of dict
        Per round: variant -> CPU per event (s); ``load`` and ``rate``.

    """
    from bench_pipeline_scaling import _rate, Listener
    from beam_observer.testing import Process
    from floor_nodes import lever_topic, LEVERS
    from harness import cpu_seconds
    from ros_run import environment
    work = tempfile.mkdtemp(prefix='beam_levers_')
    env = environment(work)
    env['PYTHONPATH'] = REPO + (os.pathsep + env['PYTHONPATH'] if env.get('PYTHONPATH') else '')
    floor = os.path.join(HERE, 'floor_nodes.py')
    procs = {}
    listener = Listener(int(env['ROS_DOMAIN_ID']))
    out = []
    try:
        for name in (*LEVERS, 'sink'):
            procs[name] = Process([sys.executable, floor, name, lever_topic(name), '--ros-args',
                                   '-r', '__ns:=/beam'], env, os.path.join(work, f'{name}.log'))
        procs['plant_node'] = Process(
            [sys.executable, '-P', '-c', LAUNCH.format(node='plant_node'), '--ros-args',
             '-r', '__ns:=/beam', '-p', 'modes:=40', '-p', 'plant.modes:=100',
             '-p', 'diagnostics.period:=0.5', '-p', 'use_sim_time:=false'],
            env, os.path.join(work, 'plant_node.log'))
        if not listener.spin_for(60.0, lambda: len(listener.records['plant_node']) >= 2):
            raise RuntimeError('levers: the plant did not report')
        dead = [n for n, p in procs.items() if p.proc.poll() is not None]
        if dead:
            raise RuntimeError(f'levers: {dead} exited:\n'
                               + '\n'.join(procs[n].output()[-800:] for n in dead))
        listener.spin_for(warmup)
        for rnd in range(rounds):
            c0 = {n: cpu_seconds(p.pid) for n, p in procs.items()}
            t0 = time.monotonic()
            listener.spin_for(window)
            t1 = time.monotonic()
            c1 = {n: cpu_seconds(p.pid) for n, p in procs.items()}
            rate = _rate(listener.records['plant_node'], t0, t1)
            row = {n: (c1[n] - c0[n]) / (t1 - t0) / rate for n in procs}
            row.update(load=os.getloadavg()[0], rate=rate)
            out.append(row)
            if log is not None:
                print(f'  levers round {rnd + 1}: {rate:.0f} steps per s, load '
                      f'{row["load"]:.1f}', file=log, flush=True)
        return out
    finally:
        for p in procs.values():
            p.stop()
        listener.close()


def levers_table(rows):
    """Tabulate `measure_levers`: each variant per event and against the full floor."""
    from floor_nodes import LEVERS
    table = Table(['variant', 'inputs taken', 'estimate from', 'CPU per event',
                   'against the floor (observer)'],
                  caption='Observer-shaped floors beside one plant (1 kHz, N = 40), CPU per plant '
                          'step, median [min - max] over the rounds; loads '
                          + ', '.join(f"{r['load']:.1f}" for r in rows) + ':')
    for name, (inputs, timer) in LEVERS.items():
        per = [r[name] for r in rows]
        table.add(name, 'yes' if inputs else 'no', 'timer' if timer else 'each output',
                  _spread(per, _us), _spread([r[name] / r['observer'] for r in rows], _ratio))
    return table


def main(argv=None):
    """Command line (see the module docstring)."""
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ['levers']:
        # levers [ROUNDS]: what merging inputs into outputs or dropping the timer would save
        rows = measure_levers(rounds=int(argv[1]) if len(argv) > 1 else 3, log=sys.stderr)
        print(levers_table(rows).markdown())
        return 0
    if argv[:1] == ['split']:
        if os.environ.get('PYTHONPATH'):
            exec(ISOLATE)       # the checkout on PYTHONPATH alone (see ISOLATE)
        # split NODE [SECONDS]: the node's CPU by part (callbacks, publish, decode, rest)
        out = cpu_split(argv[1], float(argv[2]) if len(argv) > 2 else 8.0)
        rate, load = out.pop('rate'), out.pop('load')
        per_call, calls = out.pop('per_call'), out.pop('calls')
        import beam_observer
        print(f'{argv[1]} of {os.path.dirname(os.path.dirname(beam_observer.__file__))}: '
              f'{rate:.0f} events per s, load {load:.1f}; CPU in % of one core '
              '(publish and decode are inside the callbacks):')
        for k, v in sorted(out.items(), key=lambda kv: -kv[1]):
            call = (f', {calls[k]:.0f} calls per s, {1e6 * per_call[k]:.1f} us per call'
                    if k in per_call else '')
            print(f'  {k}: {100 * v:.1f} %  ({1e6 * v / max(rate, 1.0):.0f} us per event{call})')
        return 0
    parser = run_options(argparse.ArgumentParser(description=__doc__.splitlines()[1]))
    parser.add_argument('--old-tree', default=OLD_TREE)
    parser.add_argument('--old-rev', default=OLD_REV)
    parser.add_argument('--publish', choices=('timer', 'sample'), default='timer',
                        help="the observer's observer.publish in both pipelines")
    args = parser.parse_args(argv)
    section = run(args.quick, args.rounds, args.window, args.old_tree, args.old_rev,
                  log=sys.stderr, publish=args.publish)
    print(section.markdown())
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
