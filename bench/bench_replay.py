"""
Replay speed: ``beam-observer replay`` against the live node's per-sample cost (N = 16).

A synthetic bag (`test/bag_helpers.write_plant_bag`: the modal plant at
1 kHz, ``inputs``, ``outputs`` and ``true_state`` per sample, MCAP) is
replayed with `beam_observer.bag.replay` (clock ``stamp``, with and without
the error measures); its cost per output sample is compared with the
observer node's own callbacks per sample, in this process and the same run
(``on_inputs`` + ``on_outputs`` + ``on_timer``: validate, queue, fold in,
publish the estimate and the innovation to a subscriber in this process; no
executor, so rclpy's wake-up, take and deserialisation costs, several times
larger, are not counted for the node).  Rounds alternate between the cases;
medians are reported.  Run: ``python bench/bench_replay.py [--seconds S]``;
it prints a markdown table for bench/RESULTS.md.
"""

import argparse
import os
import random
import shutil
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, os.path.join(ROOT, 'test'))

MODES = 16


def node_cost(samples, context):
    """Median seconds per sample through the observer node's callbacks (in-process)."""
    import rclpy
    from rclpy.parameter import Parameter
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import JointState
    from beam_observer.messages import JointStateWriter
    from beam_observer.observer_node import ObserverNode
    node = ObserverNode(context=context, parameter_overrides=[
        Parameter('modes', value=MODES), Parameter('observer.reorder_window', value=0.0)])
    probe = rclpy.create_node('bench_replay_probe', context=context)
    for topic in ('estimate', 'innovation'):
        probe.create_subscription(JointState, topic, lambda _m: None, qos_profile_sensor_data)
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline and not (node.pub_estimate.get_subscription_count()
                                               and node.pub_innovation.get_subscription_count()):
        time.sleep(0.02)
    out_w = JointStateWriter(node.output_names)
    in_w = JointStateWriter(node.input_names, ('effort',))
    t0 = time.time_ns() - 3600 * 10**9
    step = {'k': 0}

    def run():
        start, cpu = time.perf_counter(), time.process_time()
        for _, u, y, _, _ in samples:
            step['k'] += 1
            stamp = t0 + step['k'] * 1_000_000
            node.on_inputs(in_w.fill(stamp, u))
            node.on_outputs(out_w.fill(stamp, y))
            node.on_timer()
        return ((time.perf_counter() - start) / len(samples),
                (time.process_time() - cpu) / len(samples))
    try:
        yield run
    finally:
        node.destroy_node()
        probe.destroy_node()


def main(argv=None):
    """Print the table."""
    parser = argparse.ArgumentParser()
    parser.add_argument('--seconds', type=float, default=10.0, help='bag length')
    parser.add_argument('--rounds', type=int, default=3)
    args = parser.parse_args(argv)
    import numpy as np
    import rclpy
    from bag_helpers import plant_samples, write_plant_bag
    from beam_observer import bag
    from beam_observer.settings import load_parameter_file, Settings
    st = Settings({**load_parameter_file(os.path.join(ROOT, 'config', 'beam.yaml')),
                   'modes': MODES})
    tmp = tempfile.mkdtemp(prefix='bench_replay_')
    path = write_plant_bag(os.path.join(tmp, 'plant'), st, args.seconds)
    samples = list(plant_samples(st, min(args.seconds, 5.0)))
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    context = rclpy.Context()
    context.init(domain_id=random.randint(101, 160))
    times = {'replay': [], 'replay_no_truth': [], 'node': []}
    cpu = {k: [] for k in times}
    gen = node_cost(samples, context)
    node_run = next(gen)
    try:
        for _ in range(args.rounds):
            for key, truth in (('replay', True), ('replay_no_truth', False)):
                c0 = time.process_time()
                res = bag.replay(path, st, truth=truth)
                cpu[key].append((time.process_time() - c0) / res.outputs)
                times[key].append(res.wall_seconds / res.outputs)
            wall, c = node_run()
            times['node'].append(wall)
            cpu['node'].append(c)
    finally:
        gen.close()
        context.try_shutdown()
        shutil.rmtree(tmp, ignore_errors=True)
    med = {k: float(np.median(v)) for k, v in times.items()}
    mcpu = {k: float(np.median(v)) for k, v in cpu.items()}
    load = os.getloadavg()[0]
    print(f'| case (N = {MODES}, 1 kHz bag of {args.seconds:g} s) | wall per output sample | '
          'real time factor (wall) | CPU per output sample | real time factor (CPU) | '
          'node / this (CPU) |')
    print('| --- | --- | --- | --- | --- | --- |')
    for key, label in (('replay', 'replay, outputs + inputs + true_state (3 measures)'),
                       ('replay_no_truth', 'replay, outputs + inputs (--no-truth)'),
                       ('node', 'observer node callbacks (inputs + outputs + timer)')):
        print(f'| {label} | {med[key] * 1e6:.1f} us | {1e-3 / med[key]:.0f}x | '
              f'{mcpu[key] * 1e6:.1f} us | {1e-3 / mcpu[key]:.0f}x | '
              f'{mcpu["node"] / mcpu[key]:.2f}x |')
    print(f'\nload average (1 min) {load:.2f} on {os.cpu_count()} cores; medians of '
          f'{args.rounds} alternating rounds')
    return 0


if __name__ == '__main__':
    sys.exit(main())
