"""
Row 5: the whole pipeline against N: achieved rates and CPU per node.

For each N, ``plant_node``, ``observer_node`` and ``monitor_node`` run as
three separate processes (the installed executables, as ``ros2 run``
starts them) on the wall clock (``use_sim_time`` false, plant and observer
at 1 kHz, ``diagnostics.period`` 0.5 s), under ``/beam`` on a private
domain.  This process listens to ``/diagnostics``.  After the three nodes
report and a warm-up second, a window of a few seconds is measured:

- achieved rates from the nodes' own counters in ``/diagnostics``: plant
  steps, observer samples folded in and timer ticks, monitor matches (each
  a difference over the window divided by the wall time between the two
  reports);
- CPU per process: user + system time from ``/proc/PID/stat`` over the
  window, in % of one core.

The plant publishes ``outputs``, ``inputs`` and ``true_state`` each
period; the observer folds the samples in; the monitor pairs ``estimate``
with ``true_state`` by stamp and publishes ``error_norm_sq`` and ``error``.
"""

import math
import os
import random
import sys
import tempfile
import time

import beam_observer.blas  # noqa: F401  (first: one BLAS thread)
from beam_observer.testing import node_executable, NodeProcess
from harness import Cell, cpu_seconds, Goal, machine_busy, Section, Table
import numpy as np
from ros_run import environment

NAME = 'pipeline_scaling'
TITLE = '5. Pipeline scaling with N (plant, observer, monitor as processes)'
RATE = 1000.0
NODES = ('plant_node', 'observer_node', 'monitor_node')
COUNTERS = {'plant_node': ('rate', 'steps'), 'observer_node': ('rate', 'samples_processed'),
            'monitor_node': ('error', 'matches')}


class Listener:
    """Collect ``/diagnostics`` counters of the three nodes (in this process)."""

    def __init__(self, domain):
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
        self.context = rclpy.Context()
        self.context.init(domain_id=domain)
        self.node = rclpy.create_node('bench_listener', context=self.context)
        from rclpy.executors import SingleThreadedExecutor
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.records = {name: [] for name in NODES}     # (wall s, counter, achieved_wall_hz)
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on, 100)

    def _on(self, msg):
        now = time.monotonic()
        for status in msg.status:
            node, _, what = status.name.partition(': ')
            base = node.rsplit('/', 1)[-1]
            if base not in COUNTERS or what != COUNTERS[base][0]:
                continue
            values = {kv.key: kv.value for kv in status.values}
            try:
                count = float(values[COUNTERS[base][1]])
            except (KeyError, ValueError):
                continue
            hz = values.get('achieved_wall_hz', 'nan')
            try:
                hz = float(hz)
            except ValueError:
                hz = math.nan
            self.records[base].append((now, count, hz))

    def spin_for(self, seconds, until=None):
        """Spin for `seconds` (or until ``until()``); return whether `until` held."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            if until is not None and until():
                return True
            self.executor.spin_once(timeout_sec=0.05)
        return until() if until is not None else True

    def close(self):
        """Destroy the node and shut the context down."""
        self.executor.remove_node(self.node)
        self.node.destroy_node()
        self.executor.shutdown()
        self.context.try_shutdown()


def _rate(records, t0, t1):
    """Counter rate between the last report before `t0` and the last before `t1`."""
    before = [r for r in records if r[0] <= t0]
    upto = [r for r in records if r[0] <= t1]
    if not before or not upto or upto[-1][0] <= before[-1][0]:
        return math.nan
    return (upto[-1][1] - before[-1][1]) / (upto[-1][0] - before[-1][0])


def measure_window(listener, procs, window, warmup):
    """
    Spin `listener` for `warmup` s, then measure the pipeline `procs` over `window` s.

    Returns
    -------
    t0, t1 : float
        ``time.monotonic()`` at the start and the end of the window.
    cpu : dict
        Per node of `NODES`: its process's CPU over the window, in fractions
        of one core.
    other : float
        Cores used by every other process on the machine meanwhile
        (``/proc/stat``, less the pipeline and this process).

    """
    listener.spin_for(warmup)
    cpu0 = {n: cpu_seconds(p.pid) for n, p in procs.items()}
    busy0, me0 = machine_busy(), time.process_time()
    t0 = time.monotonic()
    listener.spin_for(window)
    t1 = time.monotonic()
    cpu1 = {n: cpu_seconds(p.pid) for n, p in procs.items()}
    busy1, me1 = machine_busy(), time.process_time()
    ours = sum(cpu1[n] - cpu0[n] for n in NODES) + (me1 - me0)
    cpu = {n: (cpu1[n] - cpu0[n]) / (t1 - t0) for n in NODES}
    return t0, t1, cpu, max((busy1 - busy0) - ours, 0.0) / (t1 - t0)


def measure(modes, window, warmup=1.0, executor=None):
    """
    Run the pipeline with `modes` modes; return rates and CPU per node.

    The plant simulates ``max(100, modes)`` modes (``plant.modes`` must be
    at least ``modes``); `executor` (``events`` or ``single``) is passed to
    the three nodes as their ``executor`` parameter (their default if None).

    Returns
    -------
    dict
        Per node: ``rate`` (counter per wall second), ``cpu`` (fraction of
        one core), ``wall_hz`` (median ``achieved_wall_hz`` of its timer, if
        reported); ``other``: cores used by every other process on the
        machine meanwhile (``/proc/stat``, less the pipeline and this one).

    """
    work = tempfile.mkdtemp(prefix='beam_scaling_')
    env = environment(work)
    domain = int(env['ROS_DOMAIN_ID'])
    ros_args = ['-r', '__ns:=/beam', '-p', f'modes:={modes}',
                '-p', f'plant.modes:={max(100, modes)}',
                '-p', 'diagnostics.period:=0.5', '-p', 'use_sim_time:=false']
    if executor is not None:
        ros_args += ['-p', f'executor:={executor}']
    procs = {}
    listener = Listener(domain)
    try:
        for name in ('observer_node', 'monitor_node', 'plant_node'):
            procs[name] = NodeProcess(node_executable(name), ros_args, env,
                                      os.path.join(work, f'{name}.log'))
        ok = listener.spin_for(60.0, lambda: all(len(listener.records[n]) >= 2
                                                 for n in NODES))
        if not ok:
            logs = '\n'.join(p.output()[-1500:] for p in procs.values())
            raise RuntimeError(f'pipeline N = {modes} did not report:\n{logs}')
        t0, t1, cpu, other = measure_window(listener, procs, window, warmup)
        out = {'other': other, 'load': os.getloadavg()[0]}
        for n in NODES:
            rec = listener.records[n]
            hz = [r[2] for r in rec if t0 <= r[0] <= t1 and math.isfinite(r[2])]
            out[n] = {'rate': _rate(rec, t0, t1), 'cpu': cpu[n],
                      'wall_hz': float(np.median(hz)) if hz else math.nan}
        return out
    finally:
        for p in procs.values():
            p.stop()
        listener.close()


def run(quick=False):
    """
    Run the benchmark.

    Parameters
    ----------
    quick : bool
        N = 16 only, a 2 s window, no verdicts.

    Returns
    -------
    Section

    """
    start = time.perf_counter()
    sizes = (16,) if quick else (16, 40, 160)
    window = 2.0 if quick else 6.0
    results = {n: measure(n, window) for n in sizes}
    table = Table(['N', 'plant steps/s', 'observer samples/s', 'observer ticks/s',
                   'monitor matches/s', 'CPU plant', 'CPU observer', 'CPU monitor',
                   'CPU total', 'CPU per sample (plant / observer / monitor)',
                   'other load'],
                  caption=f'Requested {RATE:g} Hz for plant and observer; CPU in % of one '
                          f'core over a {window:g} s window; "other load": cores used '
                          'meanwhile by every other process on the machine (this one '
                          f'excluded; the machine has {os.cpu_count()} cores and is shared):')
    for n, r in results.items():
        total = sum(r[k]['cpu'] for k in NODES)

        def rate(value):
            return Cell(f'{value:.0f}', value) if math.isfinite(value) else Cell('n/a')

        def cpu(value):
            return Cell(f'{100 * value:.0f} %', 100 * value)

        per = [r[k]['cpu'] / r[k]['rate'] * 1e6 if r[k]['rate'] > 0 else math.nan
               for k in NODES]
        table.add(str(n), rate(r['plant_node']['rate']), rate(r['observer_node']['rate']),
                  rate(r['observer_node']['wall_hz']), rate(r['monitor_node']['rate']),
                  cpu(r['plant_node']['cpu']), cpu(r['observer_node']['cpu']),
                  cpu(r['monitor_node']['cpu']), cpu(total),
                  Cell(' / '.join(f'{v:.0f} us' for v in per), per[1]),
                  Cell(f"{r['other']:.2f} cores", r['other']))
    goals = []
    if quick:
        goals.append(Goal('quick mode: no verdicts', None))
    slowest = min(min(r['plant_node']['rate'], r['observer_node']['rate'])
                  for r in results.values())
    notes = [__doc__.split('\n\n', 1)[1].strip(),
             'The issue sets no goal for this row. The slowest rate of plant or observer '
             f'here: {slowest:.0f} per s of {RATE:g}. The monitor matches fewer: it pairs '
             'an estimate with the true state of the same stamp, and a tick that folds in '
             'two samples publishes one estimate.']
    section = Section(NAME, TITLE, tables=[table], goals=goals, notes=notes)
    section.seconds = time.perf_counter() - start
    return section


if __name__ == '__main__':
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    random.seed()
    print(run(quick='--quick' in sys.argv).markdown())
