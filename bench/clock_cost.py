"""
What simulated time costs a node that does nothing: ``/clock`` at the plant's rate.

Usage::

    .venv/bin/python bench/clock_cost.py [--window 8] [--rate 1000] [--raw]

Not a ``run.py`` row (issue 22's four-process loop, results in
``RESULTS_MANUAL.md``).  On a private domain: this checkout's ``plant_node``
driving ``/clock`` at ``plant.rate`` (``plant.publish_clock``, 1x real time,
N = 16, 100 plant modes) and two idle rclpy nodes on the events executor
(timed ``spin_once``, as `beam_observer.ros.runner` spins), one with
``use_sim_time`` (rclpy's time source takes every ``/clock`` message) and
one without.  Prints each process's CPU (``/proc/PID/stat``) over the
window, in % of one core, and the load average.  Every node of the loop
pays the idle node's ``use_sim_time`` share on top of its own work.

``--raw`` adds two idle nodes on the wall clock that take ``/clock`` as
serialized bytes themselves (``raw=True``): one sets its clock's ROS-time
override from the 8 bytes (what rclpy's time source does, without the typed
message), one does nothing with them (the take alone).  Together they say
how much of the ``use_sim_time`` share a raw time source could save.
"""

import argparse
import os
import random
import subprocess
import sys
import tempfile
import time

IDLE = """
import sys, rclpy
from rclpy.experimental import EventsExecutor
from rclpy.parameter import Parameter
rclpy.init()
node = rclpy.create_node('idle_' + sys.argv[1], namespace='/beam', parameter_overrides=[
    Parameter('use_sim_time', value=sys.argv[1] == 'sim')])
executor = EventsExecutor()
executor.add_node(node)
while rclpy.ok():
    executor.spin_once(timeout_sec=0.05)
"""

IDLE_RAW = """
import struct, sys, rclpy
from rclpy.experimental import EventsExecutor
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.time import Time
from rosgraph_msgs.msg import Clock
rclpy.init()
node = rclpy.create_node('idle_raw_' + sys.argv[1], namespace='/beam')
clock = node.get_clock()
clock._set_ros_time_is_active(True)
head = struct.Struct('<iI')
if sys.argv[1] == 'override':
    def take(raw):
        sec, nsec = head.unpack_from(raw, 4)
        clock.set_ros_time_override(Time(seconds=sec, nanoseconds=nsec))
else:
    def take(raw):
        pass
node.create_subscription(Clock, '/clock', take, QoSProfile(
    depth=1, reliability=ReliabilityPolicy.BEST_EFFORT), raw=True)
executor = EventsExecutor()
executor.add_node(node)
while rclpy.ok():
    executor.spin_once(timeout_sec=0.05)
"""


def cpu_seconds(pid):
    """Return user + system CPU seconds of process `pid`."""
    with open(f'/proc/{pid}/stat') as f:
        fields = f.read().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def main(argv=None):
    """Run the plant and the two idle nodes; print their CPU."""
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('--window', type=float, default=8.0, help='seconds measured')
    p.add_argument('--rate', type=float, default=1000.0, help='plant.rate (Hz): /clock rate')
    p.add_argument('--raw', action='store_true',
                   help='also two idle nodes taking /clock as bytes (override set, or nothing)')
    args = p.parse_args(argv)
    work = tempfile.mkdtemp(prefix='beam_clockcost_')
    env = dict(os.environ, ROS_DOMAIN_ID=os.environ.get('BEAM_OBSERVER_TEST_DOMAIN',
                                                        str(random.randint(120, 200))),
               ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    procs = {}

    def start(name, cmd):
        log = open(os.path.join(work, f'{name}.log'), 'w')
        procs[name] = subprocess.Popen(cmd, env=env, stdout=log, stderr=subprocess.STDOUT)

    try:
        start('idle, use_sim_time', [sys.executable, '-c', IDLE, 'sim'])
        start('idle, wall clock', [sys.executable, '-c', IDLE, 'wall'])
        if args.raw:
            start('raw take, override', [sys.executable, '-c', IDLE_RAW, 'override'])
            start('raw take, nothing', [sys.executable, '-c', IDLE_RAW, 'nothing'])
        time.sleep(2.0)
        start('plant_node', [sys.executable, '-c', 'import sys, beam_observer.entry as e; '
                             'sys.exit(e.plant_node())',
                             '--ros-args', '-r', '__ns:=/beam', '-p', 'modes:=16',
                             '-p', 'plant.modes:=100', '-p', 'use_sim_time:=true',
                             '-p', 'plant.publish_clock:=true',
                             '-p', 'plant.real_time_factor:=1.0',
                             '-p', f'plant.rate:={args.rate}',
                             '-p', 'plant.wait_for_subscribers:=0'])
        time.sleep(6.0)
        load0 = os.getloadavg()[0]
        c0 = {k: cpu_seconds(q.pid) for k, q in procs.items()}
        t0 = time.monotonic()
        time.sleep(args.window)
        c1 = {k: cpu_seconds(q.pid) for k, q in procs.items()}
        t1 = time.monotonic()
        print(f'/clock at {args.rate:g} Hz, {args.window:g} s window, load average '
              f'{load0:.2f} at the start, {os.getloadavg()[0]:.2f} at the end; logs in {work}')
        for k in procs:
            print(f'  {k:22s} {100 * (c1[k] - c0[k]) / (t1 - t0):5.1f} % of one core')
    finally:
        for q in procs.values():
            q.kill()
            q.wait()
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
