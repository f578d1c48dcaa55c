"""
Start and stop the processes of the ROS benchmarks (rows 4 and 5).

Every process runs with this run's private ``ROS_DOMAIN_ID`` (random in
101..160: above the ids 1..100 that the test sessions use, below the range
where Fast DDS ports could meet the kernel's ephemeral ports), discovery
limited to localhost and a temporary log directory.  Processes are stopped
with SIGINT (a clean rclpy shutdown, so they write their records), then
killed if they do not exit.
"""

import json
import os
import random
import sys
import tempfile
import time

from beam_observer.testing import Process
import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
PROCS = os.path.join(HERE, 'ros_procs.py')


def environment(workdir):
    """Return the environment of the benchmark processes (a fresh domain id)."""
    env = dict(os.environ)
    env['ROS_DOMAIN_ID'] = str(random.randint(101, 160))
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env['ROS_LOG_DIR'] = os.path.join(workdir, 'roslog')
    env['PYTHONUNBUFFERED'] = '1'
    for var in ('OPENBLAS_NUM_THREADS', 'OMP_NUM_THREADS', 'MKL_NUM_THREADS'):
        env.setdefault(var, '1')
    return env


# Seconds the sink and the node under test get to stop after SIGINT (then SIGKILL).
DUT_STOP = 20.0


class LostRecord(RuntimeError):
    """A process of `hotpath_run` was killed before it wrote its record."""


def hotpath_run(kind, rates, duration, params=(), modes=40, inputs=False, pause=0.4,
                profile=None, executor='single'):
    """
    Run one DUT with a sink and a source through a rate ladder.

    Parameters
    ----------
    kind : {'relay', 'listener', 'observer', 'legacy'}
        The node under test (see ``ros_procs.py``).
    rates : sequence of float
        Sample rates (Hz), one segment each.
    duration : float
        Seconds per segment.
    params : sequence of str
        ``name=value`` parameter overrides of the DUT.
    modes : int
        N.
    inputs : bool
        Also publish ``inputs`` (the plant's second stream).
    pause : float
        Seconds between segments (the DUT drains its queue).
    profile : str, optional
        Profile the DUT with pyinstrument; the call tree goes to this file.
    executor : {'single', 'events'}
        The DUT's executor (`beam_observer.ros.runner.make_executor`).

    Returns
    -------
    dict
        ``segments`` (from the source, with CPU times of DUT, sink and
        source), ``stamps`` (every sample stamp sent, ns), ``sink`` (stamp,
        received, corrected per estimate) and ``dut`` (counter rows:
        wall ns, taken, folded, ticks, CPU s, s inside callbacks).

    """
    work = tempfile.mkdtemp(prefix='beam_hotpath_')
    env = environment(work)
    py = sys.executable
    dut_args = [py, PROCS, 'dut', '--kind', kind, '--modes', str(modes),
                '--out', os.path.join(work, 'dut.json'), '--executor', executor]
    for p in params:
        dut_args += ['--param', p]
    if profile:
        dut_args += ['--profile', profile]
    ready = os.path.join(work, 'ready')
    dut = Process(dut_args, env, os.path.join(work, 'dut.log'))
    sink = Process([py, PROCS, 'sink', '--out', os.path.join(work, 'sink.npz'),
                    '--ready', ready], env, os.path.join(work, 'sink.log'))
    src_out = os.path.join(work, 'source.json')
    src_args = [py, PROCS, 'source', '--rates', *[str(r) for r in rates], '--duration',
                str(duration), '--pause', str(pause), '--pids', f'{dut.pid},{sink.pid}',
                '--ready', ready, '--out', src_out]
    if inputs:
        src_args.append('--inputs')
    source = Process(src_args, env, os.path.join(work, 'source.log'))
    total = 40.0 + len(rates) * (duration + pause)
    status = source.wait(total)
    time.sleep(0.2)
    sink.stop(DUT_STOP)
    dut.stop(DUT_STOP)
    if status != 0 or not os.path.exists(src_out):
        raise RuntimeError(f'hot-path source failed ({status}):\n{source.output()}\n'
                           f'{dut.output()[-2000:]}\n{sink.output()[-2000:]}')
    for name, proc, path in (('node under test', dut, 'dut.json'), ('sink', sink, 'sink.npz')):
        if not os.path.exists(os.path.join(work, path)):
            raise LostRecord(f'the {name} left no {path} (exit status {proc.proc.returncode}: '
                             f'-9 = not stopped {DUT_STOP:g} s after SIGINT and killed; 0 with '
                             f'"not stopped" in the log = its own watchdog); its log ends: '
                             f'{proc.output()[-300:]!r}')
    with open(src_out) as fh:
        src = json.load(fh)
    with open(os.path.join(work, 'dut.json')) as fh:
        rows = np.array(json.load(fh)['rows'], dtype=float)
    sink_data = np.load(os.path.join(work, 'sink.npz'))
    return {'segments': src['segments'], 'stamps': np.load(src_out + '.stamps.npy'),
            'sink': {k: sink_data[k] for k in ('stamp', 'received', 'corrected')},
            'dut': rows, 'workdir': work}


def segment_metrics(run, seg, exact, drain=0.3, timer_rate=None):
    """
    Measure one segment of a `hotpath_run`.

    Parameters
    ----------
    run : dict
        From `hotpath_run`.
    seg : dict
        One of ``run['segments']``.
    exact : bool
        A sample counts as delivered only if a message with its very stamp
        arrived (the relay); otherwise the first estimate stamped at or after
        it is the one that includes it (the observer).
    drain : float
        Seconds after the segment in which folded-in samples still count.
    timer_rate : float, optional
        The DUT's timer rate (Hz), for missed periods.

    Returns
    -------
    dict
        ``rate`` (requested), ``sent_rate``, ``handled`` (fraction of the
        samples sent that the DUT took and processed), ``handled_rate``
        (samples/s), ``p50``, ``p99`` (latency, s), ``missed`` (fraction of
        timer periods without a tick), ``cpu`` (DUT, sink, source, whole
        machine: fraction of one core), ``other`` (cores used by every other
        process), ``late`` (source fell behind), ``callbacks`` (CPU time
        inside the DUT's callbacks per second) and ``own_cpu`` (the DUT's CPU
        time per second, as it measures it).

    """
    stamps = run['stamps'][seg['first']:seg['last']]
    dur = (seg['end'] - seg['start']) / 1e9
    sink = run['sink']
    keep = sink['corrected']
    est, rec = sink['stamp'][keep], sink['received'][keep]
    order = np.argsort(est, kind='stable')
    est, rec = est[order], rec[order]
    idx = np.searchsorted(est, stamps)
    ok = idx < len(est)
    if exact and len(est):
        ok &= est[np.minimum(idx, len(est) - 1)] == stamps
    lat = (rec[idx[ok]] - stamps[ok]) / 1e9 if ok.any() else np.array([np.nan])
    rows = run['dut']

    def counter(col, when):
        i = np.searchsorted(rows[:, 0], when, side='right') - 1
        return rows[max(i, 0), col] if i >= 0 else 0.0

    folded = counter(2, seg['end'] + drain * 1e9) - counter(2, seg['start'])
    ticks = counter(3, seg['end']) - counter(3, seg['start'])
    sent = max(len(stamps), 1)
    t_ticks = (rows[np.searchsorted(rows[:, 0], seg['end'], side='right') - 1, 0]
               - rows[max(np.searchsorted(rows[:, 0], seg['start'], side='right') - 1, 0), 0])
    missed = (1.0 - ticks / (t_ticks / 1e9 * timer_rate)) if timer_rate and t_ticks > 0 \
        else float('nan')
    cpu = [(b - a) / dur for a, b in zip(seg['cpu0'], seg['cpu1'])]
    other = max(cpu[-1] - sum(cpu[:-1]), 0.0) if len(cpu) > 3 else float('nan')
    t_cpu = (counter(0, seg['end']) - counter(0, seg['start'])) / 1e9
    callbacks = (counter(5, seg['end']) - counter(5, seg['start'])) / t_cpu if t_cpu > 0 \
        else float('nan')
    own_cpu = (counter(4, seg['end']) - counter(4, seg['start'])) / t_cpu if t_cpu > 0 \
        else float('nan')
    return {'rate': seg['rate'], 'sent_rate': len(stamps) / dur,
            'handled': min(folded / sent, 1.0), 'handled_rate': min(folded, sent) / dur,
            'p50': float(np.percentile(lat, 50)), 'p99': float(np.percentile(lat, 99)),
            'mean': float(np.mean(lat)), 'delivered': float(ok.mean()) if len(ok) else 0.0,
            'missed': max(missed, 0.0) if np.isfinite(missed) else missed,
            'cpu': cpu, 'other': other, 'late': seg['late'], 'callbacks': callbacks,
            'own_cpu': own_cpu}
