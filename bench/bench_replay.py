"""
Replay speed: ``beam-observer replay`` against the live node's per-sample cost (N = 16).

A synthetic bag (`beam_observer.testing.write_plant_bag`: the modal plant at
1 kHz, ``inputs``, ``outputs`` and ``true_state`` per sample, MCAP) is
replayed with `beam_observer.recorded.replay.replay` (clock ``stamp``, with and without
the error measures, in one pass, and sample by sample as an irregular bag
is), and in one pass read by the mcap library instead of the package's
scan (``reader='mcap'``: the same replay, the reading is the difference,
which says whether the hand-written scan earns its place); the hostile-file
check that every replay makes first (`beam_observer.recorded.reader.check_mcap`:
lengths, CRCs, caps, the records inside the chunks, the summary's indexes
against them) is timed alone.  The cost per output sample is compared with the observer node's own
callbacks per sample, in this process and the same run (``on_inputs`` +
``on_outputs`` + ``on_timer``: validate, queue, fold in, publish the
estimate and the innovation to a subscriber in this process; no executor,
so rclpy's wake-up, take and deserialisation costs, several times larger,
are not counted for the node).  The estimator alone, on decoded samples:
`StreamingEstimator` driven per sample as the node drives it (``add_input``,
``add_output``, ``tick``), its one pass (``run_at_stamps``), and the
observer's own calls (``fold_in``, ``propagate``, ``estimate``: the floor
of both).  Rounds alternate between the cases (each started after a
`gc.collect`, the previous case's result freed before the clock starts;
the collector stays on while timing); medians are reported, CPU
time (``time.process_time``) beside wall time because this machine is
shared.  Run alone: ``python bench/bench_replay.py [--seconds S] [--quick]``
(prints the section), or with ``bench/run.py``.
"""

import argparse
import gc
import os
import random
import shutil
import sys
import tempfile
import time

import beam_observer.blas  # noqa: F401  (before numpy: one BLAS thread)

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, HERE)                # the bench harness

MODES = 16


def node_cost(samples, context):
    """Median seconds per sample through the observer node's callbacks (in-process)."""
    import rclpy
    from rclpy.parameter import Parameter
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import JointState
    from beam_observer.recorded.templates import JointStateTemplate
    from beam_observer.ros.observer_node import ObserverNode
    node = ObserverNode(context=context, parameter_overrides=[
        Parameter('modes', value=MODES), Parameter('observer.reorder_window', value=0.0)])
    probe = rclpy.create_node('bench_replay_probe', context=context)
    for topic in ('estimate', 'innovation'):
        probe.create_subscription(JointState, topic, lambda _m: None, qos_profile_sensor_data)
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline and not (node.pub_estimate.get_subscription_count()
                                               and node.pub_innovation.get_subscription_count()):
        time.sleep(0.02)
    # the node's callbacks take the serialized bytes of a raw take
    out_w = JointStateTemplate(node.output_names, n_position=len(node.output_names))
    in_w = JointStateTemplate(node.input_names, n_effort=len(node.input_names))
    t0 = time.time_ns() - 3600 * 10**9
    step = {'k': 0}

    def run():
        start, cpu = time.perf_counter(), time.process_time()
        for _, u, y, _, _ in samples:
            step['k'] += 1
            stamp = t0 + step['k'] * 1_000_000
            node.on_inputs(in_w.fill(stamp, effort=u))
            node.on_outputs(out_w.fill(stamp, position=y))
            node.on_timer()
        return ((time.perf_counter() - start) / len(samples),
                (time.process_time() - cpu) / len(samples))
    try:
        yield run
    finally:
        node.destroy_node()
        probe.destroy_node()


def estimator_cases(settings, samples):
    """Return ``{case: run()}``: the estimator's paths on decoded samples (see the docstring)."""
    import numpy as np
    from beam_observer.core.estimator import make_observer, StreamingEstimator
    system, _ = settings.checked_system(dt=1.0 / settings['observer.rate'])
    stamps = np.array([s[0] for s in samples], dtype=np.int64)
    us = np.array([s[1] for s in samples])
    ys = np.array([s[2] for s in samples])

    def fresh(reorder=None):
        est = StreamingEstimator.from_settings(make_observer(system, settings), settings)
        if reorder is not None:
            est.configure(reorder_window=reorder)
        return est

    def per_sample():             # as the node's callbacks drive it (reorder window 0)
        est = fresh(0.0)
        add_input, add_output, tick = est.add_input, est.add_output, est.tick
        for t, u, y in zip(stamps.tolist(), us, ys):
            add_input(t, u, t)
            add_output(t, y, t)
            tick(t)

    def one_pass():
        assert fresh().run_at_stamps(stamps, ys, stamps, us) is not None

    def observer_calls():
        obs = make_observer(system, settings)
        fold_in, propagate, estimate = obs.fold_in, obs.propagate, obs.estimate
        dt = 1.0 / settings['observer.rate']
        for k, (u, y) in enumerate(zip(us, ys)):
            if k:
                propagate(dt, us[k - 1])
            fold_in(y)
            estimate()

    return {'estimator': per_sample, 'estimator_one_pass': one_pass,
            'observer_calls': observer_calls}


def mcap_library_goal(mcpu):
    """Return the goal that keeps the hand-written scan: the mcap library path misses 100x."""
    from harness import Goal
    ratio = mcpu['replay_library'] / mcpu['replay']
    return Goal('the scan is kept only while the mcap library path misses 100x real time '
                '(one pass, 3 measures, CPU time)', 1e-3 / mcpu['replay_library'] < 100,
                f'mcap library {1e-3 / mcpu["replay_library"]:.0f}x real time against the '
                f'scan\'s {1e-3 / mcpu["replay"]:.0f}x: the library path costs {ratio:.2f}x the '
                f'scan; the check before every replay {mcpu["check"] * 1e6:.2f} us per output '
                f'sample ({100 * mcpu["check"] / mcpu["replay"]:.0f} % of the replay); load '
                f'average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores.')


NAME = 'replay'
TITLE = "7. Replay of a bag: `beam-observer replay` against the node's per-sample cost (N = 16)"


def run(quick=False, seconds=None, rounds=None):
    """Time row 7 and return its `harness.Section` (`quick`: a 0.5 s bag, one round)."""
    import numpy as np
    import rclpy
    from beam_observer.studies.samples import plant_samples
    from beam_observer.testing import write_plant_bag
    from beam_observer.recorded import replay as rp
    from beam_observer.recorded.reader import check_mcap, mcap_files
    from beam_observer.config.settings import load_parameter_file, Settings
    from harness import Cell, Goal, Section, Table
    start = time.perf_counter()
    seconds = seconds or (0.5 if quick else 10.0)
    rounds = rounds or (1 if quick else 5)
    st = Settings({**load_parameter_file(os.path.join(ROOT, 'config', 'beam.yaml')),
                   'modes': MODES})
    tmp = tempfile.mkdtemp(prefix='bench_replay_')
    path = write_plant_bag(os.path.join(tmp, 'plant'), st, seconds)
    samples = list(plant_samples(st, min(seconds, 5.0)))
    files = mcap_files(path)
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    context = rclpy.Context()
    context.init(domain_id=random.randint(101, 160))
    cases = estimator_cases(st, samples)
    times = {k: [] for k in ('replay', 'replay_library', 'replay_no_truth',
                             'replay_per_sample', 'check', 'node', *cases)}
    cpu = {k: [] for k in times}
    passes = set()
    gen = node_cost(samples, context)
    node_run = next(gen)
    try:
        for _ in range(rounds):
            for key, truth, one, reader in (
                    ('replay', True, True, 'auto'), ('replay_library', True, True, 'mcap'),
                    ('replay_no_truth', False, True, 'auto'),
                    ('replay_per_sample', True, False, 'auto')):
                res = None                 # the last case's result is freed outside the clock
                gc.collect()
                c0 = time.process_time()
                res = rp.replay(path, st, truth=truth, one_pass=one, reader=reader)
                cpu[key].append((time.process_time() - c0) / res.outputs)
                times[key].append(res.wall_seconds / res.outputs)
                passes.add((key, res.one_pass))
            gc.collect()
            w0, c0 = time.perf_counter(), time.process_time()
            check_mcap(files)
            times['check'].append((time.perf_counter() - w0) / res.outputs)
            cpu['check'].append((time.process_time() - c0) / res.outputs)
            gc.collect()
            wall, c = node_run()
            times['node'].append(wall)
            cpu['node'].append(c)
            for key, case in cases.items():
                gc.collect()
                w0, c0 = time.perf_counter(), time.process_time()
                case()
                times[key].append((time.perf_counter() - w0) / len(samples))
                cpu[key].append((time.process_time() - c0) / len(samples))
    finally:
        gen.close()
        context.try_shutdown()
        shutil.rmtree(tmp, ignore_errors=True)
    med = {k: float(np.median(v)) for k, v in times.items()}
    mcpu = {k: float(np.median(v)) for k, v in cpu.items()}
    table = Table([f'case (N = {MODES}, 1 kHz bag of {seconds:g} s)', 'wall per output sample',
                   'real time factor (wall)', 'CPU per output sample',
                   'real time factor (CPU)', 'node / this (CPU)'])
    assert passes == {('replay', True), ('replay_library', True), ('replay_no_truth', True),
                      ('replay_per_sample', False)}, passes
    for key, label in (('replay', 'replay, outputs + inputs + true_state (3 measures)'),
                       ('replay_library', 'the same, read by the mcap library '
                        "(reader='mcap')"),
                       ('replay_no_truth', 'replay, outputs + inputs (--no-truth)'),
                       ('replay_per_sample', 'replay sample by sample (an irregular bag), '
                        '3 measures'),
                       ('check', 'the check before every replay (check_mcap), alone'),
                       ('node', 'observer node callbacks (inputs + outputs + timer)'),
                       ('estimator', 'StreamingEstimator per sample, as the node drives it'),
                       ('estimator_one_pass', 'StreamingEstimator.run_at_stamps (the replay)'),
                       ('observer_calls', 'observer calls alone (fold_in, propagate, '
                        'estimate)')):
        table.add(label, Cell.time(med[key]), Cell.ratio(1e-3 / med[key]),
                  Cell.time(mcpu[key]), Cell.ratio(1e-3 / mcpu[key]),
                  Cell.ratio(mcpu['node'] / mcpu[key]))
    library = mcap_library_goal(mcpu)
    goals = [] if quick else [library, Goal(
        'at least 100x real time at N = 16 (replay with the three measures, CPU time)',
        1e-3 / mcpu['replay'] >= 100,
        f'{1e-3 / mcpu["replay"]:.0f}x ({1e-3 / mcpu["replay_no_truth"]:.0f}x without '
        f'true_state; {1e-3 / mcpu["replay_per_sample"]:.0f}x sample by sample); the '
        f'estimator per sample {mcpu["estimator"] * 1e6:.1f} us as the node drives it, '
        f'{mcpu["estimator_one_pass"] * 1e6:.1f} us in one pass, the observer\'s calls '
        f'{mcpu["observer_calls"] * 1e6:.1f} us; load average {os.getloadavg()[0]:.2f} on '
        f'{os.cpu_count()} cores.')]
    notes = [__doc__.split('\n\n', 1)[1].strip()]
    return Section(NAME, TITLE, [table], goals, notes, time.perf_counter() - start)


def main(argv=None):
    """Print the section."""
    parser = argparse.ArgumentParser()
    parser.add_argument('--seconds', type=float, default=10.0, help='bag length')
    parser.add_argument('--rounds', type=int, default=5)
    parser.add_argument('--quick', action='store_true')
    args = parser.parse_args(argv)
    sys.path.insert(0, HERE)
    print(run(args.quick, None if args.quick else args.seconds,
              None if args.quick else args.rounds).markdown())
    return 0


if __name__ == '__main__':
    sys.exit(main())
