"""
CPU of plant + observer + monitor at 1 kHz under both executors, side by side.

Usage: ``ROS_DOMAIN_ID=<id> .venv/bin/python bench/executor_cpu.py [seconds]``.

Starts one pipeline per executor (``executor:=single`` in namespace
``/single``, ``executor:=events`` in ``/events``, the three node
executables each, ``config/beam.yaml``) at the same time, waits 6 s for the
start-up, then measures each process's CPU (user + system, from
``/proc/<pid>/stat``) over the window and counts the ``estimate`` and
``error_norm_sq`` messages each pipeline delivers.  Both pipelines share the
machine, so a loaded machine slows both alike; the CPU per delivered
estimate compares them when neither holds 1 kHz.  Ends every process with
SIGINT and prints its exit status.
"""

import os
import signal
import subprocess
import sys
import time

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
NODES = ('plant_node', 'observer_node', 'monitor_node')


def cpu_seconds(pid):
    """User + system CPU seconds of process `pid`."""
    with open(f'/proc/{pid}/stat') as fh:
        fields = fh.read().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def main(argv=None):
    """Run the comparison; print one row per executor."""
    argv = sys.argv[1:] if argv is None else argv
    window = float(argv[0]) if argv else 10.0
    kinds = ('single', 'events')
    bindir = os.path.dirname(sys.executable)
    procs = {}
    for kind in kinds:
        for exe in NODES:
            procs[kind, exe] = subprocess.Popen(
                [os.path.join(bindir, exe), '--ros-args', '-r', f'__ns:=/{kind}',
                 '-p', f'executor:={kind}', '--params-file',
                 os.path.join(ROOT, 'config', 'beam.yaml')],
                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    rclpy.init()
    node = rclpy.create_node('executor_cpu_probe')
    counts = {}
    for kind in kinds:
        for topic, msg_type, qos in (('estimate', JointState, qos_profile_sensor_data),
                                     ('error_norm_sq', Float64, 100)):
            counts[kind, topic] = 0

            def on(msg, key=(kind, topic)):
                counts[key] += 1
            node.create_subscription(msg_type, f'/{kind}/{topic}', on, qos)
    executor = SingleThreadedExecutor()
    executor.add_node(node)

    def spin(seconds):
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.05)
    spin(6.0)
    cpu0 = {k: cpu_seconds(p.pid) for k, p in procs.items()}
    n0 = dict(counts)
    t0 = time.monotonic()
    spin(window)
    dt = time.monotonic() - t0
    cpu1 = {k: cpu_seconds(p.pid) for k, p in procs.items()}
    print('| executor | plant | observer | monitor | total | estimates/s | error_norm_sq/s '
          '| CPU ms per estimate |')
    print('|---|---|---|---|---|---|---|---|')
    for kind in kinds:
        use = [(cpu1[kind, exe] - cpu0[kind, exe]) / dt for exe in NODES]
        est = (counts[kind, 'estimate'] - n0[kind, 'estimate']) / dt
        err = (counts[kind, 'error_norm_sq'] - n0[kind, 'error_norm_sq']) / dt
        per = 1e3 * sum(use) / est if est else float('nan')
        print(f'| {kind} | ' + ' | '.join(f'{100 * u:.1f} %' for u in use)
              + f' | {100 * sum(use):.1f} % | {est:.0f} | {err:.0f} | {per:.2f} |')
    print(f'window {dt:.1f} s, load average {os.getloadavg()[0]:.1f}')
    t_stop = time.monotonic()
    for proc in procs.values():
        proc.send_signal(signal.SIGINT)
    for (kind, exe), proc in procs.items():
        try:
            _, err = proc.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            _, err = proc.communicate()
        print(f'{kind} {exe}: exit {proc.returncode} by {time.monotonic() - t_stop:.2f} s'
              + (' (traceback)' if 'Traceback' in err else ''))
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
