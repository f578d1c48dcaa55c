"""
Does the richer plant hold 1 kHz in the pipeline?  Steps per wall second and CPU per node.

Runs the three nodes as processes (wall clock, ``config/beam.yaml``, 1 kHz)
for each plant in turn, in rounds (so that every plant sees the same load
of the shared machine), and reads from ``/diagnostics`` the plant's
``steps`` over the measured window, and from ``/proc`` each process's CPU
time over it.  Usage::

    .venv/bin/python bench/bench_plant_models.py [--seconds 8] [--rounds 2]

Prints one Markdown table (plant, steps/s, plant CPU, plant CPU per step,
observer CPU, monitor CPU, load average).  The plant holds 1 kHz on a free
core while its CPU per step stays well below 1 ms.
"""

import argparse
import os
import random
import sys
import time


PLANTS = {
    'modal, plant.modes = modes = 16 (matched)': ['-p', 'plant.modes:=16'],
    'modal, plant.modes = 100 (config)': [],
    'modal 100, plant.beam.bending_stiffness 38 (projected)':
        ['-p', 'plant.beam.bending_stiffness:=38.0'],
    'fem, 100 elements (200 modes), physical':
        ['-p', 'plant.model:=fem', '-p', 'output_model:=physical',
         '-p', 'plant.fem.elements:=100'],
    'fem, 200 elements (400 modes), physical':
        ['-p', 'plant.model:=fem', '-p', 'output_model:=physical',
         '-p', 'plant.fem.elements:=200'],
}
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CONFIG = os.path.join(ROOT, 'config', 'beam.yaml')


def _cpu(pid):
    """CPU seconds (user + system) of process `pid`."""
    with open(f'/proc/{pid}/stat') as fh:
        fields = fh.read().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def run_one(label, args, seconds, warmup=3.0):
    """Run one pipeline; return steps per wall second and CPU shares over `seconds`."""
    import rclpy
    from beam_observer.testing import NodeProcess, venv_executable
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.executors import SingleThreadedExecutor
    ns = f'bench_{random.randint(0, 10 ** 6)}'
    ctx = rclpy.Context()
    ctx.init(domain_id=int(os.environ['ROS_DOMAIN_ID']))
    node = rclpy.create_node('bench_probe', context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    steps = []

    def on_diag(msg):
        for s in msg.status:
            if s.name == f'/{ns}/plant_node: rate':
                values = {kv.key: kv.value for kv in s.values}
                steps.append((time.monotonic(), int(values['steps'])))

    node.create_subscription(DiagnosticArray, '/diagnostics', on_diag, 50)
    procs = {}
    for name in ('plant_node', 'observer_node', 'monitor_node'):
        extra = args
        if name != 'plant_node':       # the observer and monitor: the output model only
            extra = ['-p', 'output_model:=physical'] if 'output_model:=physical' in args else []
        procs[name] = NodeProcess(venv_executable(name),
                                  ['-r', f'__ns:=/{ns}', '--params-file', CONFIG, *extra])
    try:
        end = time.monotonic() + 60
        while not steps and time.monotonic() < end:
            ex.spin_once(timeout_sec=0.05)
        t_start = time.monotonic() + warmup
        while time.monotonic() < t_start:
            ex.spin_once(timeout_sec=0.05)
        cpu0 = {n: _cpu(p.pid) for n, p in procs.items()}
        s0 = steps[-1]
        w0 = time.monotonic()
        while time.monotonic() < w0 + seconds:
            ex.spin_once(timeout_sec=0.05)
        cpu1 = {n: _cpu(p.pid) for n, p in procs.items()}
        w1 = time.monotonic()
        s1 = steps[-1]
    finally:
        codes = [p.stop() for p in procs.values()]
        node.destroy_node()
        ex.shutdown()
        ctx.try_shutdown()
    rate = (s1[1] - s0[1]) / (s1[0] - s0[0]) if s1[0] > s0[0] else float('nan')
    cpu = {n: (cpu1[n] - cpu0[n]) / (w1 - w0) for n in procs}
    return rate, cpu, codes


def in_process(rounds=5, samples=1000):
    """CPU per `PlantNode._sample` (publish the sample, step the plant), no executor."""
    import numpy as np
    import rclpy
    from beam_observer.ros.plant_node import PlantNode
    from beam_observer.testing import parameters
    ctx = rclpy.Context()
    ctx.init(domain_id=int(os.environ['ROS_DOMAIN_ID']))
    nodes = {}
    for i, (label, args) in enumerate(PLANTS.items()):
        values = {a.split(':=')[0]: a.split(':=')[1] for a in args if ':=' in a}
        values = {k: (v if k in ('plant.model', 'output_model') else float(v)
                      if '.' in v else int(v)) for k, v in values.items()}
        node = PlantNode(context=ctx, namespace=f'cap{i}', parameter_overrides=parameters(values))
        node.t0_ns = 0
        node.destroy_timer(node.timer)
        nodes[label] = node
    cpu = {label: [] for label in nodes}
    for _ in range(rounds):           # interleaved: every plant sees the same load
        for label, node in nodes.items():
            c0 = time.process_time()
            for _ in range(samples):
                node._sample()
            cpu[label].append((time.process_time() - c0) / samples)
    print(f'load average {os.getloadavg()[0]:.1f}')
    print('| plant | CPU per sample (median of rounds) |')
    print('| --- | --- |')
    for label, values in cpu.items():
        print(f'| {label} | {1e6 * np.median(values):.0f} us |')
    for node in nodes.values():
        node.destroy_node()
    ctx.try_shutdown()


def main(argv=None):
    """Run every plant `--rounds` times, alternating; print the table."""
    p = argparse.ArgumentParser(description=__doc__.split('\n')[1])
    p.add_argument('--seconds', type=float, default=8.0)
    p.add_argument('--rounds', type=int, default=2)
    p.add_argument('--in-process', action='store_true',
                   help='time PlantNode._sample in this process instead (no executor)')
    args = p.parse_args(argv)
    os.environ.setdefault('ROS_DOMAIN_ID', str(random.randint(1, 100)))
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    if args.in_process:
        in_process()
        return 0
    rows = []
    for r in range(args.rounds):
        for label, extra in PLANTS.items():
            load = os.getloadavg()[0]
            rate, cpu, codes = run_one(label, extra, args.seconds)
            rows.append((label, r, rate, cpu, load, codes))
            print(f'{label} (round {r + 1}): {rate:.0f} steps/s, CPU plant '
                  f'{100 * cpu["plant_node"]:.0f} %, observer {100 * cpu["observer_node"]:.0f} '
                  f'%, monitor {100 * cpu["monitor_node"]:.0f} %, load {load:.1f}, exit {codes}',
                  file=sys.stderr, flush=True)
    print('| plant | round | plant steps per wall s (1000 requested) | CPU plant_node | '
          'plant CPU per step | CPU observer_node | CPU monitor_node | load average (1 min) |')
    print('| --- | --- | --- | --- | --- | --- | --- | --- |')
    for label, r, rate, cpu, load, _ in rows:
        print(f'| {label} | {r + 1} | {rate:.0f} | {100 * cpu["plant_node"]:.0f} % | '
              f'{1e6 * cpu["plant_node"] / rate:.0f} us | '
              f'{100 * cpu["observer_node"]:.0f} % | {100 * cpu["monitor_node"]:.0f} % | '
              f'{load:.1f} |')
    return 0


if __name__ == '__main__':
    sys.exit(main())
