"""
Recorded data, ROS side and writers: record and play, and the replay's CSV and bag.

Reading bags, the JointState codec and replay are ROS-free, in
`beam_observer.recorded` (docs/replay.md).  Writing: rosbag2 directories
through `rosbags <https://pypi.org/project/rosbags/>`_, an MCAP file
(profile ``ros2``, ``ros2msg`` schemas with the full message definitions and
``cdr`` messages, which Foxglove and PlotJuggler decode) beside a
``metadata.yaml`` of format version 8, the version Jazzy's rosbag2 writes
and reads (``ros2 bag info``/``play``).
"""

import importlib
import math
import os
from pathlib import Path
import shutil
import tempfile
import time

import numpy as np

from beam_observer.recorded.codec import (encode_float64, encode_joint_states, FLOAT64,
                                          JOINT_STATE, NS, typestore)
from beam_observer.recorded.errors import BagError
from beam_observer.recorded.reader import iter_messages, open_bag

METADATA_VERSION = 8        # what Jazzy's rosbag2 writes (rosbag2_storage BagMetadata)
# What `record` subscribes by default (relative to --namespace): the package's topics.
RECORD_TOPICS = {'outputs': JOINT_STATE, 'inputs': JOINT_STATE, 'true_state': JOINT_STATE,
                 'estimate': JOINT_STATE, 'innovation': JOINT_STATE,
                 'error_norm_sq': FLOAT64, 'state_error_sq': FLOAT64,
                 'deflection_error': FLOAT64, 'commands': 'std_msgs/msg/Float64MultiArray'}


# -- writing results ------------------------------------------------------------------
class _Staged:
    """A file or directory written under a temporary name and moved in place on success."""

    def __init__(self, path, directory=False):
        self.path = Path(path)
        if self.path.exists():
            raise BagError(f'{path} exists already: not overwriting it')
        parent = self.path.parent
        parent.mkdir(parents=True, exist_ok=True)
        self.tmp = Path(tempfile.mkdtemp(prefix=f'.{self.path.name}.', dir=parent))
        self.target = self.tmp / self.path.name
        self.directory = directory

    def commit(self):
        os.replace(self.target, self.path)
        shutil.rmtree(self.tmp, ignore_errors=True)

    def abort(self):
        shutil.rmtree(self.tmp, ignore_errors=True)


def write_csv(path, res):
    """
    Write the estimates (and innovations, error measures) of `res` to CSV `path`.

    One row per estimate: ``stamp_ns``, ``t`` (s, 9 decimals), the state, the
    innovation of its last output and the measures (empty without a truth of
    its stamp), every number as Python's ``repr`` (the shortest text that
    reads back to the same double), lines ended by CR LF as `csv` writes them.
    """
    import csv
    staged = _Staged(path)
    try:
        with open(staged.target, 'w', newline='') as fh:
            truth = any(m is not None for m in res.measures)
            csv.writer(fh).writerow(
                ['stamp_ns', 't'] + [f'xibar.{n}' for n in res.mode_names]
                + [f'etabar.{n}' for n in res.mode_names]
                + [f'innovation.{n}' for n in res.output_names]
                + (['error_norm_sq', 'state_error_sq', 'deflection_error'] if truth else []))
            for start in range(0, len(res.stamps), 4096):     # in blocks: one write each
                stop = start + 4096
                stamps = res.stamps[start:stop]
                if not stamps:
                    break
                values = np.concatenate([np.asarray(res.states[start:stop], dtype=float),
                                         np.asarray(res.last_innovations[start:stop],
                                                    dtype=float)], axis=1).tolist()
                lines = []
                for stamp, row, m in zip(stamps, values, res.measures[start:stop]):
                    line = f'{stamp},{stamp / NS:.9f},' + ','.join(map(repr, row))
                    if truth:
                        line += ',,,' if m is None else ',' + ','.join(map(repr, m))
                    lines.append(line)
                fh.write('\r\n'.join(lines) + '\r\n')
        staged.commit()
    except BaseException:
        staged.abort()
        raise


def write_bag(path, res, namespace='/beam', method=''):
    """
    Write `res` as a rosbag2 bag (MCAP, metadata version 8) at directory `path`.

    Topics: ``NS/estimate`` (JointState, xibar in ``position``, etabar in
    ``velocity``, frame ``corrected``, as the node publishes it),
    ``NS/innovation`` (the innovation of the estimate's last output, in
    ``position``, as the node publishes it), and with a
    truth ``NS/error_norm_sq``, ``NS/state_error_sq``, ``NS/deflection_error``
    (std_msgs/Float64), all at the estimate's stamp (receive time = stamp).
    """
    from rosbags.rosbag2 import StoragePlugin, Writer
    staged = _Staged(path, directory=True)
    ns = namespace.rstrip('/')
    n = len(res.mode_names)
    try:
        writer = Writer(staged.target, version=METADATA_VERSION,
                        storage_plugin=StoragePlugin.MCAP)
        writer.open()
        ts = typestore()
        qos = [default_qos()]
        est = writer.add_connection(f'{ns}/estimate', JOINT_STATE, typestore=ts,
                                    offered_qos_profiles=qos)
        innov = writer.add_connection(f'{ns}/innovation', JOINT_STATE, typestore=ts,
                                      offered_qos_profiles=qos)
        truth = any(m is not None for m in res.measures)
        meas = [writer.add_connection(f'{ns}/{name}', FLOAT64, typestore=ts,
                                      offered_qos_profiles=qos)
                for name in ('error_norm_sq', 'state_error_sq', 'deflection_error')] \
            if truth else []
        if method:
            writer.set_custom_data('beam_observer.replay', method)
        for start in range(0, len(res.stamps), 4096):     # encoded in blocks
            stamps = res.stamps[start:start + 4096]
            states = np.asarray(res.states[start:start + 4096], dtype=float)
            estimates = encode_joint_states(stamps, res.mode_names, states[:, :n],
                                            states[:, n:], frame_id='corrected')
            innovations = encode_joint_states(
                stamps, res.output_names, np.asarray(res.last_innovations[start:start + 4096],
                                                     dtype=float))
            for stamp, raw_est, raw_innov, m in zip(stamps, estimates, innovations,
                                                    res.measures[start:start + 4096]):
                writer.write(est, stamp, raw_est)
                writer.write(innov, stamp, raw_innov)
                if m is not None:
                    for conn, value in zip(meas, m):
                        writer.write(conn, stamp, encode_float64(value))
        writer.close()
        staged.commit()
    except BaseException:
        staged.abort()
        raise


def default_qos(reliable=True, depth=1000):
    """Return a rosbags ``Qos`` (reliable or best effort, volatile, keep last `depth`)."""
    from rosbags.interfaces import (Qos, QosDurability, QosHistory, QosLiveliness,
                                    QosReliability, QosTime)
    unset = QosTime(sec=0, nsec=0)        # RMW_DURATION_UNSPECIFIED: the default
    return Qos(history=QosHistory.KEEP_LAST, depth=depth,
               reliability=QosReliability.RELIABLE if reliable else QosReliability.BEST_EFFORT,
               durability=QosDurability.VOLATILE, deadline=unset, lifespan=unset,
               liveliness=QosLiveliness.AUTOMATIC, liveliness_lease_duration=unset,
               avoid_ros_namespace_conventions=False)


# -- ROS side: record and play ----------------------------------------------------------
def message_class(msgtype):
    """Return the rclpy message class of ``pkg/msg/Name``."""
    pkg, _, name = msgtype.split('/')
    try:
        return getattr(importlib.import_module(f'{pkg}.msg'), name)
    except (ImportError, AttributeError):
        raise BagError(f'message type {msgtype} is not installed here') from None


def _resolve(topic, namespace):
    return topic if topic.startswith('/') else f'{namespace.rstrip("/")}/{topic}'


def record(path, topics=None, namespace='/beam', duration=None, context=None, executor=None,
           use_sim_time=False, stop=None, log=print, discover=1.0):
    """
    Subscribe `topics` (serialised, no decoding) and write them to a rosbag2 bag.

    Parameters
    ----------
    path : str
        The bag directory to create (``<name>/<name>.mcap`` and ``metadata.yaml``).
    topics : dict, optional
        ``{topic: msgtype}``; relative names are under `namespace`
        (`RECORD_TOPICS` by default).
    namespace : str
        Of the relative topic names.
    duration : float, optional
        Wall seconds to record (None: until `stop` or Ctrl-C).
    context : rclpy.Context, optional
        An initialised context (a new one otherwise).
    executor : rclpy.executors.Executor, optional
        Spin the recorder in this executor (beside other nodes, e.g. a
        `beam_observer.testing.Pipeline`); a new one by default.
    use_sim_time : bool
        Receive times from ``/clock`` instead of the system clock.
    stop : callable, optional
        Returns True when recording must end.
    log : callable
        Takes the start line.
    discover : float
        Wall seconds to wait for the topics' publishers, whose QoS the
        subscriptions follow (reliable only if every publisher is).

    Returns
    -------
    dict
        Messages written per topic.

    """
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rosbags.rosbag2 import StoragePlugin, Writer
    wanted = {_resolve(t, namespace): ty for t, ty in (topics or RECORD_TOPICS).items()}
    own = context is None
    if own:
        context = rclpy.Context()
        context.init()
    staged = _Staged(path, directory=True)
    node = rclpy.create_node('beam_bag_recorder', context=context,
                             parameter_overrides=[Parameter('use_sim_time',
                                                            value=use_sim_time)])
    own_executor = executor is None
    if own_executor:
        executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    writer = Writer(staged.target, version=METADATA_VERSION, storage_plugin=StoragePlugin.MCAP)
    writer.open()
    ts = typestore()
    conns, counts, subs = {}, {}, []
    clock = node.get_clock()
    ok = False
    try:
        wait = time.monotonic() + discover
        while time.monotonic() < wait and not all(
                node.get_publishers_info_by_topic(t) for t in wanted):
            executor.spin_once(timeout_sec=0.02)
        for topic, msgtype in wanted.items():
            cls = message_class(msgtype)
            infos = node.get_publishers_info_by_topic(topic)
            # reliable only if every publisher is (a best-effort reader matches any)
            reliable = bool(infos) and all(
                i.qos_profile.reliability == ReliabilityPolicy.RELIABLE for i in infos)
            conns[topic] = writer.add_connection(
                topic, msgtype, typestore=ts,
                offered_qos_profiles=[default_qos(reliable)])
            counts[topic] = 0

            def on_message(raw, topic=topic):
                writer.write(conns[topic], clock.now().nanoseconds, raw)
                counts[topic] += 1

            qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE if reliable
                             else ReliabilityPolicy.BEST_EFFORT)
            subs.append(node.create_subscription(cls, topic, on_message, qos, raw=True))
        log(f'recording {len(wanted)} topics to {path}'
            + (f' for {duration:g} s' if duration else ' (Ctrl-C to stop)'))
        deadline = None if duration is None else time.monotonic() + duration
        try:
            while context.ok():
                if deadline is not None and time.monotonic() >= deadline:
                    break
                if stop is not None and stop():
                    break
                executor.spin_once(timeout_sec=0.05)
        except KeyboardInterrupt:
            pass
        writer.close()
        staged.commit()
        ok = True
    finally:
        if not ok:
            staged.abort()
        executor.remove_node(node)
        node.destroy_node()
        if own_executor:
            executor.shutdown()
        if own:
            context.try_shutdown()
    return counts


def play(path, rate=1.0, clock=False, clock_hz=40.0, topics=None, context=None, log=print,
         start_wait=0.5):
    """
    Publish a bag's messages at their recorded receive times (scaled by `rate`).

    Messages are published as recorded (serialised bytes: stamps unchanged).
    With `clock`, ``/clock`` carries the bag's time: before every message and
    at `clock_hz` in between (``ros2 bag play --clock``).

    Returns
    -------
    int
        Messages published.

    """
    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    if not (math.isfinite(rate) and rate > 0):
        raise BagError(f'--rate {rate}: expected a number > 0')
    own = context is None
    with open_bag(path) as reader:
        conns = [c for c in reader.connections if topics is None or c.topic in topics]
        if not conns:
            raise BagError(f'{path}: none of the topics {sorted(topics or [])} is in the bag')
        classes = {c.msgtype: message_class(c.msgtype) for c in conns}
        if own:
            context = rclpy.Context()
            context.init()
        node = rclpy.create_node('beam_bag_player', context=context)
        sent = 0
        try:
            pubs = {}
            for c in conns:
                if c.topic not in pubs:
                    pubs[c.topic] = node.create_publisher(
                        classes[c.msgtype], c.topic,
                        QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
            clock_pub = None
            if clock:
                from rosgraph_msgs.msg import Clock
                from beam_observer.ros.messages import ns_to_stamp
                clock_pub = node.create_publisher(Clock, '/clock', 10)
            time.sleep(start_wait)         # let subscribers match
            log(f'playing {sum(c.msgcount for c in conns)} messages on {len(pubs)} topics '
                f'at {rate:g}x' + (', publishing /clock' if clock else ''))
            t0 = wall0 = None
            next_clock = 0.0
            for conn, t_ns, raw in iter_messages(reader, conns, path):
                if t0 is None:
                    t0, wall0 = t_ns, time.monotonic()
                due = wall0 + (t_ns - t0) / NS / rate
                while True:
                    now = time.monotonic()
                    if clock_pub is not None and now >= next_clock:
                        bag_now = t0 + int((min(now, due) - wall0) * rate * NS)
                        clock_pub.publish(Clock(clock=ns_to_stamp(bag_now)))
                        next_clock = now + 1.0 / clock_hz
                    if now >= due:
                        break
                    time.sleep(min(due - now, 1.0 / clock_hz))
                if clock_pub is not None:
                    clock_pub.publish(Clock(clock=ns_to_stamp(t_ns)))
                pubs[conn.topic].publish(bytes(raw))
                sent += 1
            return sent
        except KeyboardInterrupt:
            return sent
        finally:
            node.destroy_node()
            if own:
                context.try_shutdown()
