"""
Writing rosbag2 bags without ROS: recordings, and the replay's CSV and bag (docs/recorded.md).

`BagWriter` writes a recording so that it survives its recorder: the bag
directory and its ``.mcap`` file exist from the first byte (no hidden
temporary directory); messages go into chunks of at most `CHUNK_BYTES` or
`CHUNK_SECONDS` of wall time, and each chunk is handed to the operating
system (``os.write``) with its message indexes as it closes.  A recorder
killed at any point leaves a file whose complete chunks
`beam_observer.recorded.recover.recover` (``beam-observer recover BAG``)
closes as a valid bag; a full disk (`DiskFull`) keeps the complete chunks,
names the file and counts their messages.  The summary, the ``rosbag2``
metadata record and ``metadata.yaml`` are written by `BagWriter.close`.

The replay's results go through `rosbags <https://pypi.org/project/rosbags/>`_.
Both write an MCAP file (profile ``ros2``, ``ros2msg`` schemas with the full
message definitions and ``cdr`` messages, which Foxglove and PlotJuggler
decode) beside a ``metadata.yaml`` of format version 8, the version Jazzy's
rosbag2 writes and reads (``ros2 bag info``/``play``).  `write_csv` and `write_bag`
stage their output under a temporary name and move it in place on success.
The ROS side (``record``, ``play``) is `beam_observer.ros.record_play`.
"""

import errno
import os
from pathlib import Path
import shutil
import tempfile
import time

from beam_observer.recorded.codec import (encode_float64, encode_joint_states, FLOAT64,
                                          JOINT_STATE, NS, typestore)
from beam_observer.recorded.errors import BagError, one_line
from beam_observer.recorded.metadata import (  # noqa: F401 (METADATA_VERSION: re-exported)
    bag_metadata, default_qos, dump_metadata, METADATA_VERSION, qos_yaml, write_metadata)
import numpy as np

# What `record` subscribes by default (relative to --namespace): the package's topics.
RECORD_TOPICS = {'outputs': JOINT_STATE, 'inputs': JOINT_STATE, 'true_state': JOINT_STATE,
                 'estimate': JOINT_STATE, 'innovation': JOINT_STATE,
                 'error_norm_sq': FLOAT64, 'state_error_sq': FLOAT64,
                 'deflection_error': FLOAT64, 'commands': 'std_msgs/msg/Float64MultiArray'}


# -- recording: a bag that survives its recorder ----------------------------------
CHUNK_BYTES = 1 << 20        # a chunk closes past this many bytes ...
CHUNK_SECONDS = 1.0          # ... or this many wall seconds after its first message
LIBRARY = 'beam_observer'


class DiskFull(BagError):
    """The disk filled up while writing: what reached it is kept (``path``, ``messages``)."""

    def __init__(self, path, messages, finished):
        self.path, self.messages, self.finished = path, messages, finished
        tail = ('closed as a valid bag' if finished else
                f'run `beam-observer recover {one_line(Path(path).parent, 120)}` once there '
                'is space')
        super().__init__(f'no space left on the device writing {one_line(path, 160)}: kept the '
                         f'{messages} messages that reached it ({tail})')


class _ChunkFile:
    """
    The stream `mcap.writer.Writer` writes to: held in memory, written out at `flush`.

    ``complete`` is the length of the file after the last flush that
    succeeded, always at a record boundary; after a failed one the file is
    cut back to it (`cut_back`).
    """

    def __init__(self, path):
        self.path = path
        self.fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        self.pending = bytearray()
        self.complete = 0

    def write(self, data):
        self.pending += data
        return len(data)

    def tell(self):
        return self.complete + len(self.pending)

    def flush(self):
        data = bytes(self.pending)       # (a bytearray with a view on it cannot be cut back)
        done = 0
        while done < len(data):
            done += _write(self.fd, memoryview(data)[done:])
        self.complete += done
        self.pending.clear()

    def cut_back(self):
        self.pending.clear()
        os.ftruncate(self.fd, self.complete)

    def close(self):
        os.close(self.fd)


def _write(fd, data):
    """``os.write`` (a seam for the disk-full tests)."""
    return os.write(fd, data)


class BagWriter:
    """
    A rosbag2 bag directory ``<name>/<name>.mcap`` + ``metadata.yaml``, written to survive.

    Parameters
    ----------
    path : str
        The bag directory to create (refused if it exists).
    chunk_bytes, chunk_seconds : int, float
        When the open chunk closes (and goes to disk).
    clock : callable
        Wall seconds (`time.monotonic`), for `chunk_seconds`.

    Raises
    ------
    BagError
        `path` exists.
    DiskFull
        From `write`, `tick` and `close`: the disk filled up; the file is
        cut back to its last complete chunk and closed as a valid bag if
        the space allows (``finished``).

    """

    def __init__(self, path, chunk_bytes=CHUNK_BYTES, chunk_seconds=CHUNK_SECONDS,
                 clock=time.monotonic):
        from mcap.writer import CompressionType, Writer
        self.path = Path(path)
        if self.path.exists():
            raise BagError(f'{path} exists already: not overwriting it')
        self.path.mkdir(parents=True)
        self.file = self.path / f'{self.path.name}.mcap'
        self._out = _ChunkFile(str(self.file))
        self._mcap = Writer(self._out, chunk_size=chunk_bytes,
                            compression=CompressionType.NONE)
        self._chunk_seconds = chunk_seconds
        self._clock = clock
        self._opened = None                  # wall time of the open chunk's first message
        self._schemas = {}
        self.topics = []                     # per channel (id - 1): the metadata entries
        self.written = 0                     # messages handed to the MCAP writer
        self.on_disk = 0                     # ... of which in chunks on the disk
        self._failed = False
        self.closed = False
        self._guard(lambda: (self._mcap.start(profile='ros2', library=LIBRARY),
                             self._out.flush()))

    def add_connection(self, topic, msgtype, reliable=True, msgdef=None, digest=None):
        """
        Add a channel: `topic` of `msgtype`, offered QoS reliable or best effort.

        The definition and hash come from rosbags' Jazzy type store unless
        given.  Returns the channel id for `write`.
        """
        if msgdef is None or digest is None:
            ts = typestore()
            try:
                msgdef, _ = ts.generate_msgdef(msgtype, ros_version=2)
                digest = ts.hash_rihs01(msgtype)
            except Exception:         # rosbags' KeyError/TypesysError on an unknown type
                raise BagError(f'message type {msgtype}: no definition known to write '
                               'into the bag') from None
        if msgtype not in self._schemas:
            self._schemas[msgtype] = self._mcap.register_schema(msgtype, 'ros2msg',
                                                                msgdef.encode())
        qos = qos_yaml(reliable)
        cid = self._mcap.register_channel(
            topic, 'cdr', self._schemas[msgtype],
            {'offered_qos_profiles': qos, 'topic_type_hash': digest})
        self.topics.append({'name': topic, 'type': msgtype, 'offered_qos_profiles': qos,
                            'type_description_hash': digest, 'message_count': 0,
                            'start': None, 'end': None})
        return cid

    def write(self, channel, log_time, data):
        """Write one message (serialised CDR) at `log_time` (ns)."""
        if self._failed:
            return
        if self._opened is None:
            self._opened = self._clock()
        try:
            self._mcap.add_message(channel, log_time, data, log_time)
            self.written += 1
            if self._out.pending:            # a chunk closed: out with it
                self._out.flush()
                self.on_disk = self.written
                self._opened = None
        except OSError as err:
            self._fail(err)
        topic = self.topics[channel - 1]
        topic['message_count'] += 1
        if topic['start'] is None:
            topic['start'] = topic['end'] = log_time
        elif not topic['start'] <= log_time <= topic['end']:
            topic['start'] = min(topic['start'], log_time)
            topic['end'] = max(topic['end'], log_time)

    def tick(self):
        """Close the open chunk if it is older than `chunk_seconds` (call it now and then)."""
        if (not self._failed and self._opened is not None
                and self._clock() - self._opened >= self._chunk_seconds):
            self._guard(self._close_chunk)

    def _close_chunk(self):
        self._mcap.flush()
        self.on_disk = self.written
        self._opened = None

    def _guard(self, step):
        try:
            step()
        except OSError as err:
            self._fail(err)

    def _fail(self, err):
        """Raise `DiskFull` for a full disk (after `_salvage`), `err` itself otherwise."""
        if err.errno not in (errno.ENOSPC, errno.EDQUOT, errno.EFBIG):
            raise err
        self._failed = self.closed = True
        raise self._salvage() from None

    def _salvage(self):
        """Cut the file back to its last complete chunk; close it as a valid bag if we can."""
        from beam_observer.recorded.recover import recover
        self._out.cut_back()
        self._out.close()
        try:
            report = recover(str(self.path))
            return DiskFull(str(self.file), report.messages, True)
        except (OSError, BagError):        # no room for the summary, or not even a header
            return DiskFull(str(self.file), self.on_disk, False)

    def close(self, custom_data=None):
        """Write the summary and ``metadata.yaml``; return the messages per topic."""
        if self._failed or self.closed:
            return self.counts()
        self.closed = True
        metadata = bag_metadata([self.file.name], self.topics, custom_data)

        def finish():
            self._mcap.add_metadata('rosbag2', {
                'serialized_metadata': dump_metadata(
                    metadata['rosbag2_bagfile_information']).strip()})
            self._mcap.finish()
            self._out.flush()
            self.on_disk = self.written
            write_metadata(self.path, metadata)
        self._guard(finish)
        self._out.close()
        return self.counts()

    def counts(self):
        """Messages written per topic."""
        out = {}
        for t in self.topics:
            out[t['name']] = out.get(t['name'], 0) + t['message_count']
        return out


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
