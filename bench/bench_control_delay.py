"""
The closed loop's delay (issue 14): how far the commands lag the outputs they answer.

Runs ``plant_node``, ``observer_node`` (``observer.publish: sample``) and
``controller_node`` as three processes at ``--rate`` Hz (plant and
observer), on simulated time that the plant drives at ``--rtf`` times real
time (a plant on the wall clock that cannot keep up falls behind the clock,
and the controller then rightly finds every estimate stale), the generator
off (``plant.input.kind: command``: the plant's input is the controller's
command alone), and records in this process:

- ``outputs`` (best effort, as the observer takes them): stamp ``t_k`` and
  the wall time it arrived here;
- ``commands_stamped`` (the controller's stamped copy of each command):
  the stamp of the estimate it answers, u, and its arrival time;
- ``inputs``: the input ``u_j`` the plant applied over ``[t_j, t_j+1)``.

It reports, per command answering the output ``t_k``:

1. its stamp: equal to an output's stamp (a command answers one output);
2. the application delay ``(t_j - t_k) / h``: the first plant step whose
   applied input is that command (clipped to ``plant.input_limits``).  One
   period is the least the plant's semantics allow (a command arriving
   after ``y_k`` was published acts from the next sample on); the goal is
   at most one;
3. the wall latency from ``y_k`` arriving here to its command arriving
   here (two hops and two nodes' work), beside the baseline measured in
   the same run: the wall time between consecutive outputs arriving (the
   plant's achieved period); below one period, the command is in before the
   plant's next sample.

Commands superseded before the plant's next step (two in one period) are
never applied and counted as such.

``--one-process`` runs the three nodes in one child process instead, on one
executor (`beam_observer.testing.Pipeline`: the harness a user tests their
gains with), so that a sample goes plant -> observer -> controller -> plant
on one thread without a process switch; the recording process and the
measures are the same.  ``--composed`` runs them as the installed
``composed_node plant observer controller`` (one process, one executor,
the samples, the estimate and the commands handed over without DDS).
``--split`` runs ``plant_node`` alone and ``composed_node observer
controller`` (the estimate in process, samples and commands over DDS).
``--compare`` runs the three processes, then ``--split``, then
``--composed``, one after the other in this run, each with the load
average beside it.  Usage::

    .venv/bin/python bench/bench_control_delay.py --duration 20
    .venv/bin/python bench/bench_control_delay.py --duration 20 --one-process
    .venv/bin/python bench/bench_control_delay.py --duration 20 --compare
    .venv/bin/python bench/bench_control_delay.py --duration 20 --split
    .venv/bin/python bench/bench_control_delay.py --duration 20 --monitor   # four processes
    .venv/bin/python bench/bench_control_delay.py --duration 20 --monitor --monitor-nice 0
    .venv/bin/python bench/bench_control_delay.py -p modes:=16 -p plant.modes:=16

The machine is shared (other agents' jobs): say so beside any number.
"""

import argparse
import os
import random
import subprocess
import sys
import time

import beam_observer.blas  # noqa: F401  (first: one BLAS thread)
from beam_observer.ros.demo import stop_processes
from beam_observer.ros.executables import find_executable
from beam_observer.ros.messages import stamp_to_ns
from harness import cpu_seconds
import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
NODES = ('observer_node', 'controller_node', 'plant_node')
# config/beam.yaml (N = 16, 100 plant modes, the default design) on the lightly damped
# beam, where the spillover check passes (on the lossless one the controller refuses).
DEFAULT_PARAMS = ('plant.damping_ratio:=0.002', 'beam.damping_ratio:=0.002')


def _parse(argv):
    p = argparse.ArgumentParser(description=__doc__.split('\n')[1])
    p.add_argument('--config', default=os.path.join(ROOT, 'config', 'beam.yaml'))
    p.add_argument('--duration', type=float, default=20.0, help='wall seconds recorded')
    p.add_argument('--rate', type=float, default=1000.0, help='plant.rate = observer.rate, Hz')
    p.add_argument('--rtf', type=float, default=1.0, help='plant.real_time_factor')
    p.add_argument('-p', '--param', action='append', default=None, metavar='NAME:=VALUE',
                   help='a parameter for every node (default: ' + ' '.join(DEFAULT_PARAMS) + ')')
    p.add_argument('--probe-executor', choices=('events', 'single'), default='events',
                   help="this recording process's executor")
    p.add_argument('--one-process', action='store_true',
                   help='the three nodes in one process on one executor (testing.Pipeline)')
    p.add_argument('--composed', action='store_true',
                   help='the three nodes as one composed_node process')
    p.add_argument('--monitor', action='store_true',
                   help='also monitor_node, as its own process (the four-process loop)')
    p.add_argument('--monitor-nice', default=None, metavar='N',
                   help="with --monitor: the monitor's niceness, 0 .. 19 (default: the launch "
                        "file's monitor_nice, 10: started with its prefix, nice -n 10)")
    p.add_argument('--split', action='store_true',
                   help='plant_node alone, observer and controller as one composed_node')
    p.add_argument('--compare', action='store_true',
                   help='three processes, then --split, then --composed, in this run')
    return p.parse_args(argv)


def one_process_main(argv):
    """
    Spin plant, observer and controller in this process until SIGINT (``--one-process``).

    ``argv``: the parameter file, then ``NAME:=VALUE`` items.  The nodes stop
    as the executables do (`beam_observer.ros.runner`).
    """
    import beam_observer.ros.runner as runner
    from beam_observer.config.settings import load_parameter_file
    from beam_observer.testing import Pipeline
    import rclpy
    from rclpy.signals import SignalHandlerOptions
    import yaml
    overrides = dict(load_parameter_file(argv[0]))
    for item in argv[1:]:
        name, _, value = item.partition(':=')
        overrides[name] = yaml.safe_load(value)
    sim_time = bool(overrides.pop('use_sim_time', False))
    stop = runner.StopSignals('bench_control_delay')
    stop.starting()
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    context = rclpy.get_default_context()
    pipeline = Pipeline(context, overrides, sim_time=sim_time,
                        nodes=('plant', 'observer', 'controller'))
    print(f'one process: plant, observer, controller on {pipeline.executor_kind}', flush=True)
    try:
        runner.spin(pipeline.executor, stop, context)
    except Exception:           # noqa: B902  (a take interrupted by the shutdown)
        if context.ok():
            raise
    stop.stopping()
    pipeline.destroy()
    stop.close()
    rclpy.try_shutdown()
    return 0


def monitor_prefix(args):
    """Return the monitor's command prefix as the launch file gives it (``monitor_nice``)."""
    import shlex
    from beam_observer.config.launching import ARGUMENTS, launch_plan, node_prefix
    given = {name: default for name, default, _ in ARGUMENTS}
    given.update(params_file=args.config, publish_clock='false')
    if args.monitor_nice is not None:
        given['monitor_nice'] = args.monitor_nice
    prefix = node_prefix(launch_plan(given), 'monitor_node')
    return shlex.split(prefix) if prefix else []


def _mode(args):
    if args.composed:
        return 'one composed_node'
    if args.split:
        return 'plant_node + composed_node observer controller'
    if args.monitor:
        prefix = ' '.join(monitor_prefix(args)) or 'no prefix'
        return f'four processes (with monitor_node: {prefix})'
    return 'one process (Pipeline)' if args.one_process else 'three processes'


def _load():
    try:
        return os.getloadavg()
    except OSError:
        return (float('nan'),) * 3


def main(argv=None):
    """Run the three nodes, record, print the delay distribution; 0 on success."""
    args = _parse(argv)
    if args.monitor_nice is not None:
        from beam_observer.config.launching import LaunchArgumentError
        if not args.monitor:
            print('bench_control_delay: --monitor-nice needs --monitor', file=sys.stderr)
            return 2
        try:
            monitor_prefix(args)
        except LaunchArgumentError as err:
            print(f'bench_control_delay: --monitor-nice: {err}', file=sys.stderr)
            return 2
    if args.compare:
        rest = [a for a in (sys.argv[1:] if argv is None else argv) if a != '--compare']
        return max(main(rest), main(rest + ['--split']), main(rest + ['--composed']))
    from beam_observer.ros.demo import private_environment
    domain, logdir, env = private_environment(
        int(os.environ.get('BEAM_OBSERVER_TEST_DOMAIN') or random.randint(101, 160)),
        'beam_control_delay_')
    import rclpy
    from beam_observer.ros.runner import make_executor
    from rclpy.qos import qos_profile_sensor_data, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState

    params = list(args.param or DEFAULT_PARAMS)
    params += ['plant.input.kind:=command', 'observer.publish:=sample',
               f'plant.rate:={args.rate}', f'observer.rate:={args.rate}',
               'use_sim_time:=true', 'plant.publish_clock:=true',
               f'plant.real_time_factor:={args.rtf}',
               # no monitor here: nobody subscribes true_state, the plant would wait
               # plant.wait_timeout for it (config/beam.yaml waits for one subscriber)
               'plant.wait_for_subscribers:=0']
    ros_args = ['-r', '__ns:=/beam', '--params-file', args.config]
    for item in params:
        ros_args += ['-p', item]
    h_ns = int(round(1e9 / args.rate))
    load0 = _load()
    print(f'bench_control_delay: domain {domain}, logs in {logdir}; load average '
          f'{load0[0]:.1f} {load0[1]:.1f} {load0[2]:.1f} on {os.cpu_count()} CPUs (shared '
          f'machine); parameters {" ".join(params)}; '
          f'{_mode(args)}; recorder on '
          f'{args.probe_executor}', flush=True)
    rclpy.init()
    node = rclpy.create_node('delay_probe', namespace='/beam')
    # the recorder takes three 1 kHz topics: on the events executor it perturbs the loop less
    executor = make_executor(args.probe_executor)
    executor.add_node(node)
    outputs = {}               # stamp -> arrival (ns, monotonic)
    commands = []              # (stamp, arrival, u, status)
    inputs = []                # (stamp, u)
    clock = time.monotonic_ns
    recording = [False]

    def on_outputs(msg):
        if recording[0]:
            outputs[stamp_to_ns(msg.header.stamp)] = clock()

    def on_command(msg):
        if recording[0]:
            commands.append((stamp_to_ns(msg.header.stamp), clock(),
                             np.array(msg.effort), msg.header.frame_id))

    def on_inputs(msg):
        if recording[0]:
            inputs.append((stamp_to_ns(msg.header.stamp), np.array(msg.effort)))

    reliable = QoSProfile(depth=10000, reliability=ReliabilityPolicy.RELIABLE)
    node.create_subscription(JointState, 'outputs', on_outputs, qos_profile_sensor_data)
    node.create_subscription(JointState, 'commands_stamped', on_command, reliable)
    node.create_subscription(JointState, 'inputs', on_inputs, reliable)
    procs, logs = [], []
    if args.one_process:
        commands_to_start = [('one_process', [sys.executable, os.path.abspath(__file__),
                                              '--child-one-process', args.config, *params])]
    elif args.composed:
        commands_to_start = [('composed', [find_executable('composed_node'), 'plant',
                                           'observer', 'controller', '--ros-args', *ros_args])]
    elif args.split:
        commands_to_start = [('composed', [find_executable('composed_node'), 'observer',
                                           'controller', '--ros-args', *ros_args]),
                             ('plant_node', [find_executable('plant_node'), '--ros-args',
                                             *ros_args])]
    else:
        commands_to_start = [(name, [find_executable(name), '--ros-args', *ros_args])
                             for name in NODES]
    if args.monitor:
        # as the launch file starts it: its prefix (nice -n monitor_nice), then the node
        commands_to_start.append(('monitor_node', monitor_prefix(args) + [
            find_executable('monitor_node'), '--ros-args', *ros_args]))
    try:
        for name, command in commands_to_start:
            log = open(os.path.join(logdir, f'{name}.log'), 'w')
            logs.append(log)
            procs.append(subprocess.Popen(command, env=env, stdout=log,
                                          stderr=subprocess.STDOUT))
        deadline = time.monotonic() + 120
        # composed: the controller takes the estimate in process (no DDS subscription)
        while node.count_publishers('commands_stamped') < 1 or node.count_publishers(
                'inputs') < 1 or (node.count_publishers('estimate')
                                  if args.composed or args.split
                                  else node.count_subscribers('estimate')) < 1:
            executor.spin_once(timeout_sec=0.05)
            if time.monotonic() > deadline or any(p.poll() is not None for p in procs):
                print('bench_control_delay: the nodes did not start; see ' + logdir,
                      file=sys.stderr)
                return 1
        end = time.monotonic() + 3.0              # discovery and the first repairs
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.01)
        recording[0] = True
        cpu0 = time.process_time()
        nodes0 = [cpu_seconds(p.pid) for p in procs]
        wall0 = time.monotonic()
        end = wall0 + args.duration
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.01)
        recording[0] = False
        cpu = time.process_time() - cpu0
        wall = time.monotonic() - wall0
        node_cpu = [(b - a) / wall for a, b in zip(nodes0, [cpu_seconds(p.pid) for p in procs])]
    finally:
        stop_processes(procs, logs)
        node.destroy_node()
        executor.shutdown()
        rclpy.try_shutdown()
    load1 = _load()
    report(commands, outputs, inputs, h_ns, args.duration)
    names = (['plant, observer, controller'] if args.one_process or args.composed
             else ['observer + controller', 'plant_node'] if args.split else list(NODES))
    names += ['monitor_node'] if args.monitor else []
    print('CPU over the record (fraction of one core): ' + ', '.join(
        f'{name} {c:.2f}' for name, c in zip(names, node_cpu)))
    print(f'({_mode(args)}; this process: {cpu:.1f} s CPU recording; load average at the '
          f'start {load0[0]:.1f}, at the end {load1[0]:.1f}; '
          'the machine is shared with other agents: timings are upper bounds)')
    return 0


def report(commands, outputs, inputs, h_ns, duration):
    """Print the stamp match, the application delay in periods and the wall latency."""
    cmd = [c for c in commands if c[3] == 'command']
    print(f'recorded {duration:g} s: {len(outputs)} outputs, {len(cmd)} commands, '
          f'{len(inputs)} applied inputs (h = {h_ns / 1e6:g} ms)')
    if not cmd or not inputs:
        print('nothing to match')
        return
    matched = sum(1 for c in cmd if c[0] in outputs)
    print(f'1. stamps: {matched} of {len(cmd)} commands carry the stamp of an output '
          'received here (the others answer outputs this best-effort subscriber lost)')
    stamps = np.array([s for s, _ in inputs])
    applied = np.array([u for _, u in inputs])
    delays, superseded = [], 0
    for stamp, _, u, _ in cmd:
        k = np.searchsorted(stamps, stamp)
        found = None
        for j in range(k, min(k + 50, len(stamps))):
            if np.allclose(applied[j], u, rtol=1e-12, atol=1e-300):
                found = j
                break
        if found is None:
            superseded += 1
        else:
            delays.append((stamps[found] - stamp) / h_ns)
    delays = np.round(np.array(delays)).astype(int)
    total = len(cmd)
    bins = (('0', delays <= 0), ('1', delays == 1), ('2', delays == 2), ('3', delays == 3),
            ('4-10', (delays >= 4) & (delays <= 10)), ('> 10', delays > 10))
    dist = ', '.join(f'{name}: {int(np.sum(m))} ({100 * np.mean(m) * len(delays) / total:.2f} %)'
                     for name, m in bins if np.any(m))
    if delays.size:
        dist += (f' (median {np.median(delays):g}, p90 {np.percentile(delays, 90):g}, p99 '
                 f'{np.percentile(delays, 99):g}, max {delays.max()} periods)')
    within = np.sum(delays <= 1)
    print(f'2. application delay (t_j - t_k) / h: {dist}; never applied (superseded in the '
          f'same period or beyond the record): {superseded} ({100 * superseded / total:.2f} %)'
          f'; at most one period: {within} of {total} ({100 * within / total:.2f} %)')
    lat = np.array([(arr - outputs[s]) / 1e6 for s, arr, _, _ in cmd if s in outputs])
    arrivals = np.array([outputs[s] for s in sorted(outputs)])
    base = np.diff(arrivals) / 1e6
    if lat.size and base.size:
        p = [50, 90, 99, 99.9]
        lq = np.percentile(lat, p)
        period = float(np.median(base))
        print('3. wall latency here, y_k arrival -> its command arrival (ms): '
              + ', '.join(f'p{q:g} {v:.3f}' for q, v in zip(p, lq))
              + f', max {lat.max():.3f}; baseline: outputs arrive every {period:.3f} ms '
              f'(median; {1e3 / period:.0f} per wall second); median latency / period '
              f'{lq[0] / period:.2f}; latency within one achieved period: '
              f'{100 * np.mean(lat <= period):.2f} %')


if __name__ == '__main__':
    if sys.argv[1:2] == ['--child-one-process']:
        sys.exit(one_process_main(sys.argv[2:]))
    sys.exit(main())
