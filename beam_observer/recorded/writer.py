"""
Writing rosbag2 bags without ROS: the replay's CSV and bag (docs/recorded.md).

rosbag2 directories through `rosbags <https://pypi.org/project/rosbags/>`_, an
MCAP file (profile ``ros2``, ``ros2msg`` schemas with the full message
definitions and ``cdr`` messages, which Foxglove and PlotJuggler decode)
beside a ``metadata.yaml`` of format version 8, the version Jazzy's rosbag2
writes and reads (``ros2 bag info``/``play``).  `write_csv` and `write_bag`
stage their output under a temporary name and move it in place on success.
The ROS side (``record``, ``play``) is `beam_observer.ros.record_play`.
"""

import os
from pathlib import Path
import shutil
import tempfile

from beam_observer.recorded.codec import (encode_float64, encode_joint_states, FLOAT64,
                                          JOINT_STATE, NS, typestore)
from beam_observer.recorded.errors import BagError
import numpy as np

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
