"""
Recorded data: rosbag2 bags in and out, and the observer run offline on a bag.

Library: `rosbags <https://pypi.org/project/rosbags/>`_ (pure Python) reads
rosbag2 directories of both storages (sqlite3, the pre-Iron default, and
MCAP, Jazzy's default) and bare ``.mcap`` files, and writes rosbag2
directories: an MCAP file (profile ``ros2``, ``ros2msg`` schemas with the full
message definitions and ``cdr`` messages, which Foxglove and PlotJuggler
decode) beside a ``metadata.yaml`` of format version 8, the version Jazzy's
rosbag2 writes and reads (``ros2 bag info``/``play``).  ``mcap`` +
``mcap-ros2-support`` write MCAP only (no ``metadata.yaml``, no sqlite3) and
iterate about 6x slower here (32 us against 5.7 us per message): they are used
in the tests, as the independent reader and writer.

Replay (`replay`) runs the estimator the observer node runs,
`beam_observer.core.estimator.StreamingEstimator`, with the node's validation
(`beam_observer.ros.messages.read_vector`: the same rejection reasons), on the
``outputs`` and ``inputs`` of a bag.  What the node calls "now" is, with
``clock='stamp'`` (the default), each sample's own stamp, the samples taken in
stamp order (a bounded sort window of `SORT_WINDOW` of stamp time; inputs
before outputs of the same stamp, as the plant publishes them): every sample
arrives in time, and the estimate at each output stamp is the one the live
node computes whenever nothing arrived late, was dropped or timed out
(stamp order, zero-order hold of the inputs between their stamps, the same
floating-point operations).  With ``clock='receive'`` "now" is the bag's
receive time and the estimator is advanced on a grid of ticks at
``observer.rate`` on that axis, as the node's timer does: late arrivals,
input waits and staleness happen as they did for the recorder (whose receive
times are close to, not equal to, the observer's).

A regular bag (one layout per topic, every message valid, stamp order within
the sort window, the inputs covering each output in time) is replayed in one
pass: the MCAP records are read in blocks (`mcap_batch`), the JointStates
decoded per block (`decode_joint_states`) and folded in by
`StreamingEstimator.run_at_stamps`, which makes the per-sample path's
observer calls, so the result is the same to the bit; anything else is
replayed sample by sample (`ReplayResult.one_pass` says which).

JointState messages are decoded and encoded here (`decode_joint_state`,
`encode_joint_state` and their block forms: little-endian CDR, checked
against rosbags' own codec in the tests) because rosbags' generic
deserialiser costs ~20 us a message.
"""

import bisect
from collections import deque
import contextlib
from dataclasses import dataclass
import importlib
import math
import os
from pathlib import Path
import shutil
import struct
import tempfile
import time

import numpy as np

NS = 1_000_000_000
JOINT_STATE = 'sensor_msgs/msg/JointState'
FLOAT64 = 'std_msgs/msg/Float64'
METADATA_VERSION = 8        # what Jazzy's rosbag2 writes (rosbag2_storage BagMetadata)
SORT_WINDOW = NS            # stamp order restored within 1 s of stamp time
# The one-pass replay holds the selected messages in memory: bags whose MCAP files are
# larger than this are replayed sample by sample (streamed), whatever their shape.
ONE_PASS_MAX_BYTES = 2 << 30
DEFAULT_TOPICS = {'outputs': '/beam/outputs', 'inputs': '/beam/inputs',
                  'true_state': '/beam/true_state'}
# What `record` subscribes by default (relative to --namespace): the package's topics.
RECORD_TOPICS = {'outputs': JOINT_STATE, 'inputs': JOINT_STATE, 'true_state': JOINT_STATE,
                 'estimate': JOINT_STATE, 'innovation': JOINT_STATE,
                 'error_norm_sq': FLOAT64, 'state_error_sq': FLOAT64,
                 'deflection_error': FLOAT64, 'commands': 'std_msgs/msg/Float64MultiArray'}


class BagError(Exception):
    """A bag (or an argument about one) that cannot be used: one line for the user."""


_TYPESTORE = None


def typestore():
    """Return the Jazzy type store of rosbags (message definitions, RIHS01 hashes)."""
    global _TYPESTORE
    if _TYPESTORE is None:
        from rosbags.typesys import get_typestore, Stores
        _TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
    return _TYPESTORE


# -- JointState CDR ------------------------------------------------------------------
_U32 = struct.Struct('<I')
_HEAD = struct.Struct('<iII')
_EMPTY = np.zeros(0)


class MalformedMessage(ValueError):
    """Serialised bytes that are not a JointState; ``reason`` is ``malformed``."""

    reason = 'malformed'

    def __init__(self, detail):
        self.detail = detail
        super().__init__(f'malformed: {detail}')


@dataclass(slots=True)
class JointStateSample:
    """A decoded ``sensor_msgs/JointState`` (the fields `read_vector` reads)."""

    stamp_ns: int
    frame_id: str
    name: list
    position: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray


def _align(off, n):
    """Align `off` (absolute, the CDR body starting at byte 4) to `n`."""
    return 4 + ((off - 4 + n - 1) & ~(n - 1))


def _parse(buf):
    if len(buf) < 16:
        raise MalformedMessage(f'{len(buf)} bytes, shorter than a JointState header')
    sec, nsec, flen = _HEAD.unpack_from(buf, 4)
    end = 16 + flen
    if flen < 1 or end > len(buf):
        raise MalformedMessage('frame_id runs past the end')
    frame = bytes(buf[16:end - 1]).decode('utf-8', 'replace')
    off = _align(end, 4)
    names_start = off
    (count,) = _U32.unpack_from(buf, off)
    off += 4
    if count > len(buf):
        raise MalformedMessage(f'{count} names in {len(buf)} bytes')
    names = []
    for _ in range(count):
        off = _align(off, 4)
        (n,) = _U32.unpack_from(buf, off)
        if n < 1 or off + 4 + n > len(buf):
            raise MalformedMessage('a name runs past the end')
        names.append(bytes(buf[off + 4:off + 3 + n]).decode('utf-8', 'replace'))
        off += 4 + n
    names_end = off
    arrays = []
    for _ in range(3):
        off = _align(off, 4)
        (n,) = _U32.unpack_from(buf, off)
        off += 4
        if n:
            off = _align(off, 8)
            if off + 8 * n > len(buf):
                raise MalformedMessage(f'an array of {n} values runs past the end')
        arrays.append((off, n))
        off += 8 * n
    return sec * NS + nsec, frame, names, names_start, names_end, arrays


class JointStateDecoder:
    """
    Decode little-endian CDR ``sensor_msgs/JointState`` quickly.

    The layout of the last message (names and array offsets) is kept: a
    message of the same length, frame length and name bytes is decoded with
    two unpacks and three ``frombuffer`` views (about 2 us).
    """

    def __init__(self):
        self._key = None

    def __call__(self, raw):
        """
        Return the `JointStateSample` of the serialised bytes `raw`.

        Raises
        ------
        MalformedMessage
            Bytes that do not hold a JointState (truncated, bad lengths).

        """
        buf = raw if isinstance(raw, bytes) else bytes(raw)
        try:
            if len(buf) < 16:
                raise MalformedMessage(f'{len(buf)} bytes, shorter than a JointState header')
            if buf[1] != 1:
                return self._generic(buf)
            sec, nsec, flen = _HEAD.unpack_from(buf, 4)
            key = self._key
            if key is not None and key[0] == len(buf) and key[1] == flen \
                    and buf[key[2]:key[3]] == key[4]:
                names, arrays = key[5], key[6]
                stamp = sec * NS + nsec
                frame = buf[16:15 + flen].decode('utf-8', 'replace') if flen > 1 else ''
            else:
                stamp, frame, names, start, end, arrays = _parse(buf)
                self._key = (len(buf), flen, start, end, buf[start:end], names, arrays)
            # the slice is a new bytes object, so the view is 8-byte aligned: a CDR
            # array sits at 4 mod 8 in the message, and copying an unaligned view
            # (read_vector copies) costs 7x more
            pos, vel, eff = (np.frombuffer(buf[off:off + 8 * n], '<f8') if n else _EMPTY
                             for off, n in arrays)
        except struct.error as err:
            raise MalformedMessage(f'truncated ({err})') from None
        return JointStateSample(stamp, frame, names, pos, vel, eff)

    @staticmethod
    def _generic(buf):
        try:
            msg = typestore().deserialize_cdr(buf, JOINT_STATE)
        except Exception as err:          # rosbags raises several kinds on bad bytes
            raise MalformedMessage(f'not a JointState ({type(err).__name__})') from None
        stamp = int(msg.header.stamp.sec) * NS + int(msg.header.stamp.nanosec)
        return JointStateSample(stamp, msg.header.frame_id, list(msg.name),
                                np.asarray(msg.position, float), np.asarray(msg.velocity, float),
                                np.asarray(msg.effort, float))


decode_joint_state = JointStateDecoder()


def encode_joint_state(stamp_ns, names, position=(), velocity=(), effort=(), frame_id=''):
    """
    Serialise a ``sensor_msgs/JointState`` to little-endian CDR bytes.

    Parameters
    ----------
    stamp_ns : int
        ``header.stamp`` (ns).
    names : sequence of str
        ``name``.
    position, velocity, effort : array_like
        The three arrays (empty by default).
    frame_id : str
        ``header.frame_id``.

    """
    out = bytearray(b'\x00\x01\x00\x00')
    sec, nsec = divmod(int(stamp_ns), NS)

    def string(text):
        data = text.encode('utf-8') + b'\x00'
        out.extend(bytes(_align(len(out), 4) - len(out)))
        out.extend(_U32.pack(len(data)))
        out.extend(data)

    out.extend(struct.pack('<iI', sec, nsec))
    string(frame_id)
    out.extend(bytes(_align(len(out), 4) - len(out)))
    out.extend(_U32.pack(len(names)))
    for name in names:
        string(name)
    for values in (position, velocity, effort):
        values = np.ascontiguousarray(values, dtype='<f8')
        out.extend(bytes(_align(len(out), 4) - len(out)))
        out.extend(_U32.pack(values.size))
        if values.size:
            out.extend(bytes(_align(len(out), 8) - len(out)))
            out.extend(values.tobytes())
    return bytes(out)


def encode_joint_states(stamps_ns, names, position=None, velocity=None, effort=None,
                        frame_id=''):
    """
    Serialise many ``sensor_msgs/JointState`` of one layout at once (`encode_joint_state`).

    Parameters
    ----------
    stamps_ns : array_like of int, shape (n,)
        ``header.stamp`` of each message (ns).
    names : sequence of str
        ``name``, the same in all.
    position, velocity, effort : array_like, shape (n, len), optional
        The arrays, one row per message (absent: empty).
    frame_id : str
        ``header.frame_id``, the same in all.

    Returns
    -------
    list of bytes
        The bytes `encode_joint_state` gives for each message: the first one
        is encoded by it, the others copy its layout with their own stamp
        and values.

    """
    stamps = np.asarray(stamps_ns, dtype=np.int64)
    n = len(stamps)
    blocks = [np.zeros((n, 0)) if b is None else np.ascontiguousarray(b, dtype='<f8')
              for b in (position, velocity, effort)]
    if not n:
        return []
    first = encode_joint_state(int(stamps[0]), names, *(b[0] for b in blocks),
                               frame_id=frame_id)
    *_, arrays = _parse(first)
    rows = np.tile(np.frombuffer(first, dtype=np.uint8), (n, 1))
    sec, nsec = np.divmod(stamps, NS)
    rows[:, 4:8] = sec.astype('<i4').view(np.uint8).reshape(n, 4)
    rows[:, 8:12] = nsec.astype('<u4').view(np.uint8).reshape(n, 4)
    for (off, size), block in zip(arrays, blocks):
        if size:
            rows[:, off:off + 8 * size] = block.view(np.uint8).reshape(n, 8 * size)
    size = rows.shape[1]
    data = rows.tobytes()
    return [data[k * size:(k + 1) * size] for k in range(n)]


def encode_float64(value):
    """Serialise a ``std_msgs/Float64``."""
    return b'\x00\x01\x00\x00\x00\x00\x00\x00' + struct.pack('<d', value)


# -- opening bags -------------------------------------------------------------------
def open_bag(path):
    """
    Open a rosbag2 directory (sqlite3 or MCAP) or a bare ``.mcap`` file for reading.

    Returns
    -------
    contextlib.closing
        Of the opened ``rosbags.rosbag2.Reader``: ``with open_bag(p) as reader``.

    Raises
    ------
    BagError
        Not there, not a bag, unreadable metadata or storage, truncated.

    """
    from rosbags.rosbag2 import Reader
    from rosbags.rosbag2.errors import ReaderError
    p = Path(path)
    if not p.exists():
        raise BagError(f'{path}: no such bag (a rosbag2 directory or a .mcap file)')
    try:
        reader = Reader(p)
        reader.open()
    except ReaderError as err:
        raise BagError(f'{path}: not a readable rosbag2 bag: {_cut(err)}') from None
    except Exception as err:       # rosbags' storage layers raise their own kinds
        raise BagError(f'{path}: not a readable rosbag2 bag ({type(err).__name__}: '
                       f'{_cut(err)})') from None
    return contextlib.closing(reader)


def _cut(text, limit=200):
    text = str(text).replace('\n', ' ')
    return text if len(text) <= limit else text[:limit - 3] + '...'


def connections_of(reader, topic, msgtype=JOINT_STATE, required=True):
    """
    Return the bag's connections on `topic`, checked to carry `msgtype`.

    Raises
    ------
    BagError
        `topic` absent (if `required`; the topics present are listed) or of
        another type.

    """
    found = [c for c in reader.connections if c.topic == topic]
    if not found:
        if not required:
            return []
        have = ', '.join(sorted({f'{c.topic} ({c.msgtype})' for c in reader.connections}))
        raise BagError(f'topic {topic} is not in the bag (it has: {_cut(have or "nothing")})')
    wrong = [c.msgtype for c in found if c.msgtype != msgtype]
    if wrong:
        raise BagError(f'topic {topic} carries {wrong[0]}, expected {msgtype}')
    return found


def iter_messages(reader, connections, path):
    """
    Yield ``(connection, receive_ns, raw)`` in receive-time order.

    Raises
    ------
    BagError
        The storage is cut short or corrupt part-way (what was read before
        is not used: the caller writes nothing).

    """
    try:
        yield from reader.messages(connections=connections)
    except BagError:
        raise
    except Exception as err:      # struct/zstd/sqlite/rosbags errors on a damaged file
        raise BagError(f'{path}: the bag is damaged part-way ({type(err).__name__}: '
                       f'{_cut(err)}); nothing written') from None


def _mcap_files(path):
    """Return the MCAP files of a bag that `mcap_messages` can scan, else None (rosbags)."""
    p = Path(path)
    if p.is_file():
        return [p] if p.suffix == '.mcap' else None
    import yaml
    try:
        with open(p / 'metadata.yaml') as fh:
            info = yaml.load(fh, Loader=getattr(yaml, 'CSafeLoader', yaml.SafeLoader))[
                'rosbag2_bagfile_information']
        if info.get('storage_identifier') != 'mcap' or info.get('compression_mode'):
            return None
        files = [p / f for f in info['relative_file_paths']]
    except (OSError, KeyError, TypeError, yaml.YAMLError):
        return None
    return files if all(f.suffix == '.mcap' and f.is_file() for f in files) else None


_MAGIC = b'\x89MCAP0\r\n'
_REC = struct.Struct('<BQ')
_MSG = struct.Struct('<HIQ')
_U64 = struct.Struct('<Q')


def _decompressor(name):
    """Chunk decompression, rosbags' own (zstd, lz4: its dependencies)."""
    try:
        from rosbags.rosbag2.storage_mcap import DECOMPRESSORS
    except ImportError:          # an internal of rosbags: without it, uncompressed only
        DECOMPRESSORS = {'': lambda data, size: data}
    try:
        return DECOMPRESSORS[name]
    except KeyError:
        raise BagError(f'MCAP chunk compression {name!r} is not supported') from None


def _string(buf, off):
    (n,) = _U32.unpack_from(buf, off)
    return bytes(buf[off + 4:off + 4 + n]).decode('utf-8', 'replace'), off + 4 + n


def _channel(buf, off, topics, wanted):
    """Note a channel record's id in `wanted` if its topic is one of `topics`."""
    cid = struct.unpack_from('<H', buf, off)[0]
    topic, _ = _string(buf, off + 4)
    if topic in topics:
        wanted[cid] = topic


def _mcap_blocks(files, topics):
    """
    Yield ``(path, wanted, data)``: runs of MCAP records that may hold messages on `topics`.

    `data` is a chunk's records (decompressed) or one message record outside
    chunks; `wanted` maps the channel ids seen so far on `topics` to the topic,
    and scanning `data` (`_block_messages`) adds the channels it declares.

    Raises
    ------
    BagError
        A record that runs past the end of the file (cut short), or no data
        end record.

    """
    topics = set(topics)
    for path in files:
        wanted = {}
        with open(path, 'rb') as fh:
            if fh.read(8) != _MAGIC:
                raise BagError(f'{path}: not an MCAP file')
            while True:
                head = fh.read(9)
                if len(head) < 9:
                    raise BagError(f'{path}: cut short (no data end record); nothing written')
                op, length = _REC.unpack(head)
                if op in (0x0F, 0x02):          # data end, footer: the data section is over
                    break
                if op not in (0x04, 0x05, 0x06):
                    fh.seek(length, 1)
                    continue
                body = fh.read(length)
                if len(body) < length:
                    raise BagError(f'{path}: cut short inside a record; nothing written')
                if op == 0x04:
                    _channel(body, 0, topics, wanted)
                elif op == 0x05:
                    yield path, wanted, head + body
                else:
                    size = struct.unpack_from('<Q', body, 16)[0]
                    comp, off = _string(body, 28)
                    (n,) = struct.unpack_from('<Q', body, off)
                    yield path, wanted, _decompressor(comp)(body[off + 8:off + 8 + n], size)


def _block_messages(path, wanted, topics, data, off=0):
    """Yield ``(topic, log_time_ns, start, stop)`` of the wanted messages in `data` from `off`."""
    end = len(data)
    while off < end:
        op, length = _REC.unpack_from(data, off)
        start, off = off + 9, off + 9 + length
        if off > end:
            raise BagError(f'{path}: a chunk is damaged; nothing written')
        if op == 0x05:
            cid, _, log_time = _MSG.unpack_from(data, start)
            if cid in wanted:
                yield wanted[cid], log_time, start + 22, off
        elif op == 0x04:
            _channel(data, start, topics, wanted)


def mcap_messages(files, topics):
    """
    Yield ``(topic, log_time_ns, raw)`` of the messages on `topics`, in file order.

    A direct scan of the MCAP records (message records inside chunks or not),
    about 4x cheaper per message than rosbags' reader.  The order is the
    order written, which for a recorder is the order received.  A file cut
    short or damaged raises `BagError` (`_mcap_blocks`, `_block_messages`).
    """
    topics = set(topics)
    for path, wanted, data in _mcap_blocks(files, topics):
        for topic, log_time, start, stop in _block_messages(path, wanted, topics, data):
            yield topic, log_time, data[start:stop]


_SCAN_MIN = 8         # periods of records a vectorised run must cover (`_periodic_run`)


def _strided(arr, start, count, step, size):
    """Return the `count` rows of `size` bytes of `arr` at ``start + k * step`` (a view)."""
    return np.lib.stride_tricks.as_strided(arr[start:], shape=(count, size),
                                           strides=(step, 1), writeable=False)


def _ints(arr, start, count, step, size, dtype):
    """Return the little-endian integers of `size` bytes at ``start + k * step`` in `arr`."""
    return np.ascontiguousarray(_strided(arr, start, count, step, size)).view(dtype)[:, 0]


def _periodic_run(data, arr, off):
    """
    Find message records that repeat with a period from `off`, checked at once.

    A recorder writes the same messages in the same order at every sample, so
    a chunk is a repetition of a few records of fixed lengths.  The first
    records give the period (up to 4 records of distinct channels); every
    repetition is then checked on the bytes (opcode, length, channel id) with
    numpy, and the run ends at the first repetition that differs.

    Returns
    -------
    (int, int, list) or None
        ``(repetitions, period_bytes, [(channel, offset in the period,
        record length), ...])``, or None when there is no run of at least
        `_SCAN_MIN` repetitions (then scan record by record).

    """
    end = len(data)
    recs, o = [], off
    while len(recs) < 8 and o + 9 + 22 <= end:
        op, length = _REC.unpack_from(data, o)
        if op != 0x05 or length < 22 or o + 9 + length > end:
            break
        recs.append((struct.unpack_from('<H', data, o + 9)[0], o - off, length))
        o += 9 + length
    for period in range(1, min(4, len(recs) // 2) + 1):
        first, second = recs[:period], recs[period:2 * period]
        if [(c, n) for c, _, n in first] != [(c, n) for c, _, n in second] \
                or len({c for c, _, _ in first}) < period:
            continue
        size = sum(9 + n for _, _, n in first)
        count = (end - off) // size
        if count < _SCAN_MIN:
            return None
        ok = np.ones(count, dtype=bool)
        for cid, inner, length in first:
            at = off + inner
            ok &= (_strided(arr, at, count, size, 1)[:, 0] == 0x05) \
                & (_ints(arr, at + 1, count, size, 8, '<u8') == length) \
                & (_ints(arr, at + 9, count, size, 2, '<u2') == cid)
        good = count if ok.all() else int(np.argmin(ok))
        return (good, size, first) if good >= _SCAN_MIN else None
    return None


class _Collector:
    """The wanted messages of a bag by kind, as blocks of equal-length rows (`mcap_batch`)."""

    def __init__(self, kinds):
        self.kinds = kinds
        self.blocks = {k: [] for k in kinds}       # (n, length) uint8 arrays, in file order
        self.loose = {k: [] for k in kinds}        # single messages not yet in a block
        self.codes, self.loose_codes = [], []
        self.count = 0
        self.first = self.last = None

    def one(self, kind, log_time, raw):
        self.loose[kind].append(raw)
        self.loose_codes.append(self.kinds.index(kind))
        self.count += 1
        if self.first is None:
            self.first = log_time
        self.last = log_time

    def _settle(self):
        for kind, raws in self.loose.items():
            if raws:
                size = len(raws[0])
                if any(len(r) != size for r in raws):
                    self.blocks[kind].append(None)        # lengths differ: not one layout
                else:
                    self.blocks[kind].append(np.frombuffer(b''.join(raws), dtype=np.uint8)
                                             .reshape(len(raws), size))
                raws.clear()
        if self.loose_codes:
            self.codes.append(np.array(self.loose_codes, dtype=np.int8))
            self.loose_codes.clear()

    def run(self, arr, count, step, columns, times):
        """
        Add `count` repetitions of a run: `columns` ``[(kind, body offset, length)]``.

        The records of a column start every `step` bytes; `times` the receive
        times of the first and last message.
        """
        self._settle()
        for kind, body, length in columns:     # views of the chunk (copied once, by `rows`)
            self.blocks[kind].append(_strided(arr, body + 22, count, step, length - 22))
        self.codes.append(np.tile(np.array([self.kinds.index(k) for k, _, _ in columns],
                                           dtype=np.int8), count))
        self.count += count * len(columns)
        if self.first is None:
            self.first = times[0]
        self.last = times[1]

    def rows(self, kind):
        """Return all messages of `kind` as one ``(n, length)`` block, or None (lengths differ)."""
        self._settle()
        blocks = self.blocks[kind]
        if not blocks or any(b is None or b.shape[1] != blocks[0].shape[1] for b in blocks):
            return None
        return blocks[0] if len(blocks) == 1 else np.concatenate(blocks)


def mcap_batch(files, kind_of, total, progress=None):
    """
    Read the messages of `kind_of`'s topics at once: `_Batch` of blocks by kind.

    The same records as `mcap_messages`, in the same order, but a run of
    records that repeats (`_periodic_run`) is cut into rows with numpy
    instead of record by record.

    Raises
    ------
    BagError
        As `mcap_messages`.

    """
    kinds = sorted(set(kind_of.values()))
    out = _Collector(kinds)
    topics = set(kind_of)
    for path, wanted, data in _mcap_blocks(files, topics):
        arr = np.frombuffer(data, dtype=np.uint8)
        off, end = 0, len(data)
        retry = 0 if len(data) > 4096 else end       # small blocks: record by record
        while off < end:
            found = None
            if off >= retry:
                found = _periodic_run(data, arr, off)
                if found is None:
                    retry = off + 64 * 32             # a few dozen records before trying again
            if found is not None:
                count, size, first = found
                columns = [(kind_of[wanted[cid]], off + inner + 9, length)
                           for cid, inner, length in first if cid in wanted]
                if columns:
                    t0 = _U64.unpack_from(data, columns[0][1] + 6)[0]       # log_time
                    t1 = _U64.unpack_from(data, columns[-1][1] + (count - 1) * size + 6)[0]
                    out.run(arr, count, size, columns, (t0, t1))
                off += count * size
                continue
            # record by record up to the next message record that may start a run
            op, length = _REC.unpack_from(data, off)
            stop = off + 9 + length
            if stop > end:
                raise BagError(f'{path}: a chunk is damaged; nothing written')
            record = data[off:stop]
            for topic, log_time, start, fin in _block_messages(path, wanted, topics, record):
                out.one(kind_of[topic], log_time, record[start:fin])
            off = stop
        if progress is not None:
            progress(min(1.0, out.count / total))
    rows = {k: out.rows(k) for k in kinds}          # (settles the loose messages)
    codes = np.concatenate(out.codes) if out.codes else np.zeros(0, dtype=np.int8)
    return _Batch(rows, {k: np.flatnonzero(codes == i) for i, k in enumerate(kinds)},
                  out.count, out.first, out.last)


def _guard_call(function, path, *args):
    """Call `function`; what a damaged file raises part-way becomes one `BagError`."""
    try:
        return function(*args)
    except BagError:
        raise
    except Exception as err:
        raise BagError(f'{path}: the bag is damaged part-way ({type(err).__name__}: '
                       f'{_cut(err)}); nothing written') from None


def _guard(stream, path):
    """Re-raise what a damaged file raises part-way as one `BagError`."""
    try:
        yield from stream
    except BagError:
        raise
    except Exception as err:
        raise BagError(f'{path}: the bag is damaged part-way ({type(err).__name__}: '
                       f'{_cut(err)}); nothing written') from None


# -- replay ---------------------------------------------------------------------------
class ReplayResult:
    """
    What `replay` computed and counted.

    Attributes
    ----------
    stamps, states : list
        One per estimate: its stamp (ns) and ``(xibar, etabar)`` concatenated.
    innovations, innovation_stamps : list
        ``y - C1 xibar`` before each fold, and the output's stamp.
    last_innovations : list
        Per estimate, the innovation of its last output.
    measures : list
        Per estimate ``(e_N^2, state_err^2, deflection)``, or None without a
        true state of its stamp.
    rejected : dict
        ``(topic kind, reason) -> count``; ``last_reject`` the last one's text.
    messages, outputs, inputs, truths : int
        Messages read (all, and per kind).
    bag_seconds, wall_seconds : float
        The span of receive times, and how long the replay took.
    counters : dict
        The estimator's counters at the end.
    one_pass : bool
        Whether the bag was regular enough for the one-pass path
        (`StreamingEstimator.run_at_stamps`), else replayed sample by sample.

    """

    def __init__(self, mode_names, output_names):
        self.mode_names, self.output_names = list(mode_names), list(output_names)
        self.stamps, self.states, self.measures, self.last_innovations = [], [], [], []
        self.innovations, self.innovation_stamps = [], []
        self.rejected, self.counters, self.last_reject = {}, {}, ''
        self.messages = self.outputs = self.inputs = self.truths = 0
        self.bag_seconds = self.wall_seconds = 0.0
        self.one_pass = False


class _Truth:
    """``true_state`` by stamp (a bounded window); the error measures computed in batches."""

    def __init__(self, settings, system, window=100_000, batch=4096):
        self.settings, self.system, self.window, self.batch = settings, system, window, batch
        self.n_modes = system.n_modes
        self.by_stamp = {}
        self.order = deque()
        self.m = None
        self.errors = None          # ErrorMeasures of the truth's modes (the first one)
        self._pending = []            # (index into the results, truth, state)

    def add(self, sample):
        m = len(sample.name)
        if len(sample.position) != m or len(sample.velocity) != m or m < self.n_modes:
            raise MalformedMessage(f'true_state has {len(sample.name)} names, '
                                   f'{len(sample.position)} positions and '
                                   f'{len(sample.velocity)} velocities; expected the same '
                                   f'number, at least {self.n_modes} (the modes of the '
                                   'estimate)')
        if self.m is None:
            from beam_observer.core.projection import ErrorMeasures
            self.m = m
            # the observer's own spectrum when the truth has its modes (the same beam)
            self.errors = ErrorMeasures(self.system.spectrum if m == self.n_modes
                                        else self.settings.system(m).spectrum)
        elif m != self.m:
            raise MalformedMessage(f'true_state has {m} modes, earlier ones {self.m}')
        self.by_stamp[sample.stamp_ns] = np.concatenate([sample.position, sample.velocity])
        self.order.append(sample.stamp_ns)
        while len(self.order) > self.window:
            self.by_stamp.pop(self.order.popleft(), None)

    def match(self, index, stamp, state, out):
        """Queue the estimate `index` for its measures (None stays if no truth has its stamp)."""
        truth = self.by_stamp.get(stamp)
        if truth is not None:
            self._pending.append((index, truth, state))
            if len(self._pending) >= self.batch:
                self.flush(out)

    def flush(self, out):
        """Compute the queued measures at once (the formulas of `core.projection`)."""
        if not self._pending:
            return
        idx = [p[0] for p in self._pending]
        z = np.array([p[1] for p in self._pending])
        zb = np.array([p[2] for p in self._pending])
        self._pending = []
        for i, m in zip(idx, self.measures(z, zb)):
            out[i] = m

    def measures(self, z, zb):
        """
        Return ``(e_N^2, state_err^2, deflection)`` per row (`ErrorMeasures.block`).

        `z`: truths, shape (n, 2M); `zb`: estimates, shape (n, 2N).
        """
        return list(zip(*(a.tolist() for a in self.errors.block(z, zb))))

    def match_all(self, stamps, states, truth_stamps, truths, out):
        """
        `match` and `flush` for whole arrays at once: the same blocks, so the same values.

        `stamps` (int64, increasing) and `states` (n, 2N) of the estimates,
        `truth_stamps` (int64, increasing) and `truths` ``(xi, eta)``, two
        arrays (n_t, M); every truth is in the window (the caller checked).
        """
        at = np.minimum(np.searchsorted(truth_stamps, stamps), len(truth_stamps) - 1)
        found = np.flatnonzero(truth_stamps[at] == stamps)
        for start in range(0, len(found), self.batch):
            block = found[start:start + self.batch]
            rows = at[block]
            values = self.measures(tuple(_take(t, rows) for t in truths),
                                   _take(states, block))
            first, last = int(block[0]), int(block[-1])
            if last - first + 1 == len(block):          # every estimate has its truth
                out[first:last + 1] = values
            else:
                for i, m in zip(block.tolist(), values):
                    out[i] = m


def _take(array, index):
    """``array[index]`` for int `index`: a view when it is a range (no copy)."""
    if len(index) and index[-1] - index[0] + 1 == len(index) and np.all(np.diff(index) == 1):
        return array[index[0]:index[-1] + 1]
    return array[index]


@dataclass
class _Batch:
    """The messages of a bag in receive order, grouped by kind (`mcap_batch`)."""

    rows: dict            # kind -> (n, length) uint8 block of its messages, or None (irregular)
    order: dict           # kind -> their positions in the receive order of all messages
    count: int = 0
    first: int = None     # receive times (ns) of the first and last message
    last: int = None


def decode_joint_states(rows):
    """
    Decode serialised JointStates that share one layout at once, or return None.

    The first message is parsed (`JointStateDecoder`); every other byte but
    the stamp and the array values must be the same in all of them (the same
    frame, names, lengths and padding), which is checked on the whole block.

    Parameters
    ----------
    rows : ndarray of uint8, shape (n, length), or list of bytes
        The messages, one per row (bytes of one length are stacked).

    Returns
    -------
    tuple or None
        ``(stamps, sample, (position, velocity, effort))``: int64 stamps
        (ns), the first message as a `JointStateSample`, and each array as an
        ``(n, len)`` float64 block.  None when the messages differ in layout,
        are not little-endian CDR or do not parse (then decode them one by
        one: `decode_joint_state`).

    """
    if isinstance(rows, list):
        if not rows or any(len(r) != len(rows[0]) for r in rows):
            return None
        rows = np.frombuffer(b''.join(rows), dtype=np.uint8).reshape(len(rows), -1)
    if rows is None or not len(rows):
        return None
    size = rows.shape[1]
    head = rows[0].tobytes()
    if size < 16 or head[1] != 1:
        return None
    try:
        _, frame, names, _, _, arrays = _parse(head)
    except (MalformedMessage, struct.error):
        return None
    # every byte outside the stamp and the arrays, compared as runs of columns
    cuts = sorted([(4, 12), *((off, off + 8 * n) for off, n in arrays)])
    for a, b in zip([0, *(stop for _, stop in cuts)], [*(start for start, _ in cuts), size]):
        if b > a and len(rows) > 1 and np.any(rows[1:, a:b] != rows[0, a:b]):
            return None
    stamps = (np.ascontiguousarray(rows[:, 4:8]).view('<i4')[:, 0].astype(np.int64) * NS
              + np.ascontiguousarray(rows[:, 8:12]).view('<u4')[:, 0])
    blocks = tuple(np.asarray(np.ascontiguousarray(rows[:, off:off + 8 * n]).view('<f8'), float)
                   if n else np.zeros((len(rows), 0)) for off, n in arrays)
    sample = JointStateSample(int(stamps[0]), frame, names, *(b[0] for b in blocks))
    return stamps, sample, blocks


def _fits(sample, block, names):
    """Whether every message of a block passes `read_vector` (the names, length, values)."""
    from beam_observer.ros.messages import MAX_ABS
    return (sample.name == names and block.shape[1] == len(names)
            and bool(np.all(np.abs(block) <= MAX_ABS)))


def _replay_batch(batch, est, res, out_names, in_names, tracker, progress=None):
    """
    Replay a regular bag at once (`StreamingEstimator.run_at_stamps`); False: not regular.

    Regular: every message of a kind has one layout and passes the node's
    validation, the receive order is stamp order within `SORT_WINDOW` (so
    the sort buffer of `replay` gives full stamp order), the true states
    have distinct stamps, and the estimator takes the run (its conditions).
    Then the result is the per-sample loop's, bit for bit; otherwise nothing
    is changed and the caller replays sample by sample (which counts what
    is irregular).
    """
    decoded = {k: decode_joint_states(batch.rows[k]) for k, at in batch.order.items()
               if len(at)}
    if 'outputs' not in decoded or any(d is None for d in decoded.values()):
        return False
    o_stamps, o_sample, o_blocks = decoded['outputs']
    if not _fits(o_sample, o_blocks[0], out_names):
        return False
    empty = (np.zeros(0, dtype=np.int64), None, (None, None, np.zeros((0, len(in_names)))))
    i_stamps, i_sample, i_blocks = decoded.get('inputs', empty)
    if i_sample is not None and not _fits(i_sample, i_blocks[2], in_names):
        return False
    # stamp order within the sort window, in receive order (all kinds)
    stamps = np.empty(batch.count, dtype=np.int64)
    for k, (st, _, _) in decoded.items():
        stamps[batch.order[k]] = st
    if len(stamps) > 1 and np.any(
            stamps[1:] < np.maximum.accumulate(stamps)[:-1] - SORT_WINDOW):
        return False
    t_stamps = None
    if 'true_state' in decoded:
        t_stamps, t_sample, (t_pos, t_vel, _) = decoded['true_state']
        t_sort = np.argsort(t_stamps, kind='stable')
        t_stamps = t_stamps[t_sort]
        if np.any(np.diff(t_stamps) <= 0):
            return False
        try:
            tracker.add(t_sample)          # the node-side checks of true_state, once
        except MalformedMessage:
            return False
    o_sort = np.argsort(o_stamps, kind='stable')
    i_sort = np.argsort(i_stamps, kind='stable')
    out_s = o_stamps[o_sort]
    if t_stamps is not None:
        # a true state stays in the window (`_Truth`) until its output is folded in
        rw = est.reorder_window_ns
        arrived = np.searchsorted(t_stamps, out_s + rw, 'left' if rw else 'right')
        if np.any(arrived - np.searchsorted(t_stamps, out_s, 'left') >= tracker.window):
            return False
    run = est.run_at_stamps(out_s, o_blocks[0][o_sort], i_stamps[i_sort],
                            i_blocks[2][i_sort],
                            None if progress is None else lambda f: progress(0.2 + 0.8 * f))
    if run is None:
        return False
    res.messages = batch.count
    res.outputs, res.inputs = len(o_stamps), len(i_stamps)
    res.truths = 0 if t_stamps is None else len(t_stamps)
    stamp_list = run.stamps.tolist()
    res.stamps, res.states = stamp_list, list(run.states)
    res.innovation_stamps, res.innovations = list(stamp_list), run.innovations
    res.last_innovations = list(run.innovations)
    res.measures = [None] * len(stamp_list)
    if t_stamps is not None:
        tracker.match_all(run.stamps, run.states, t_stamps,
                          (_take(t_pos, t_sort), _take(t_vel, t_sort)), res.measures)
    return True


def replay(bag, settings, topics=None, clock='stamp', progress=None, truth=True,
           fast=True, one_pass=True):
    """
    Run the observer node's estimator on a bag's ``outputs`` and ``inputs``.

    Parameters
    ----------
    bag : str
        A rosbag2 directory or ``.mcap`` file.
    settings : Settings
        The node's parameters (``modes``, ``observer.*``, ``beam.*``).
    topics : dict, optional
        ``{'outputs': ..., 'inputs': ..., 'true_state': ...}`` (`DEFAULT_TOPICS`).
    clock : {'stamp', 'receive'}
        What "now" is for the estimator (see the module docstring).
    progress : callable, optional
        ``progress(fraction)``.
    truth : bool
        Read ``true_state`` (if the bag has it) and compute the error measures.
    fast : bool
        Scan MCAP files directly (`mcap_messages`); False: rosbags' reader
        (always for sqlite3 and compressed bags).
    one_pass : bool
        With ``clock='stamp'`` and a direct scan, replay a regular bag in one
        pass (`StreamingEstimator.run_at_stamps`: the same result, bit for
        bit, see `ReplayResult.one_pass`), if its MCAP files hold at most
        `ONE_PASS_MAX_BYTES` (they are read into memory); False: always
        sample by sample.

    Returns
    -------
    ReplayResult
        One estimate per output folded in (``stamp``) or, with ``receive``,
        one per tick that folded outputs in (what the node publishes).

    Raises
    ------
    BagError
        The bag or a topic cannot be used (nothing computed).

    """
    from beam_observer.core.estimator import make_observer, SampleRejected, StreamingEstimator
    from beam_observer.ros.messages import read_vector, SampleError
    if clock not in ('stamp', 'receive'):
        raise BagError(f'--clock {clock}: expected stamp or receive')
    names = {**DEFAULT_TOPICS, **(topics or {})}
    if len(set(names.values())) < len(names):
        raise BagError(f'topics {names}: outputs, inputs and true_state must be different')
    system, _ = settings.checked_system(dt=1.0 / settings['observer.rate'])
    # the observer and the timing rules exactly as the observer node builds them
    from beam_observer.config.settings import OBSERVER_ARGUMENTS
    from beam_observer.core.errors import translated
    with translated(OBSERVER_ARGUMENTS):                 # the core's names as keys
        est = StreamingEstimator.from_settings(make_observer(system, settings), settings)
    out_names, in_names = list(system.output_names), list(system.input_names)
    res = ReplayResult(list(system.mode_names), out_names)
    t_start = time.perf_counter()
    with open_bag(bag) as reader:
        conns = {'outputs': connections_of(reader, names['outputs']),
                 'inputs': connections_of(reader, names['inputs'], required=False),
                 'true_state': (connections_of(reader, names['true_state'], required=False)
                                if truth else [])}
        total = sum(c.msgcount for cs in conns.values() for c in cs) or 1
        tracker = _Truth(settings, system) if conns['true_state'] else None
        decoders = {k: JointStateDecoder() for k in conns}
        rejected = res.rejected

        def reject(kind, err):
            key = (kind, err.reason)
            rejected[key] = rejected.get(key, 0) + 1
            res.last_reject = f'{kind}: {err.reason}: {getattr(err, "detail", err)}'

        def record(done):
            if not done:
                return
            for stamp, innovation in done:
                res.innovation_stamps.append(stamp)
                res.innovations.append(innovation)
            res.last_innovations.append(done[-1][1])
            stamp = est.time_ns
            # estimate(), as the node publishes it: reading .xi would settle the pending
            # correction and break the fused step the node runs (round-off apart)
            state = np.concatenate(est.observer.estimate())
            res.stamps.append(stamp)
            res.states.append(state)
            res.measures.append(None)
            if tracker is not None:
                tracker.match(len(res.measures) - 1, stamp, state, res.measures)

        def feed(kind, sample, now):
            if kind == 'outputs':
                res.outputs += 1
                y = read_vector(sample, 'position', out_names)
                est.add_output(sample.stamp_ns, y, now)
                return True
            if kind == 'inputs':
                res.inputs += 1
                est.add_input(sample.stamp_ns, read_vector(sample, 'effort', in_names), now)
            else:
                res.truths += 1
                tracker.add(sample)
            return False

        first = last = None
        every = max(1, total // 50)
        # stamp clock: a bounded sort buffer restores stamp order; inputs first at one stamp
        buf, seq, newest = deque(), 0, -1
        queued = deque()            # stamps of outputs queued in the estimator
        reorder = est.reorder_window_ns
        tick_ns = int(round(NS / settings['observer.rate']))
        next_tick = None

        def release(sample_stamp):
            # fold in, one at a time, every output due before this stamp
            while queued and queued[0] + reorder <= sample_stamp:
                record(est.advance(queued.popleft() + reorder))

        def handle(kind, sample, now):
            try:
                if feed(kind, sample, now) and clock == 'stamp':
                    queued.append(sample.stamp_ns)
            except (SampleError, SampleRejected, MalformedMessage) as err:
                reject(kind, err)

        selected = [c for cs in conns.values() for c in cs]
        kind_of = {c.topic: k for k, cs in conns.items() for c in cs}
        files = _mcap_files(bag) if fast else None
        if files is not None:
            stream = mcap_messages(files, kind_of)
        else:
            stream = ((c.topic, t, raw) for c, t, raw in iter_messages(reader, selected, bag))
        if files is not None and clock == 'stamp' and one_pass \
                and sum(f.stat().st_size for f in files) <= ONE_PASS_MAX_BYTES:
            # progress: reading the first fifth, folding in the rest
            batch = _guard_call(mcap_batch, bag, files, kind_of, total,
                                None if progress is None else lambda f: progress(0.2 * f))
            res.one_pass = _replay_batch(batch, est, res, out_names, in_names, tracker,
                                         progress)
            if res.one_pass:
                first, last = batch.first, batch.last
                stream = ()                # done: the per-sample loop below has nothing to do
            else:                          # irregular: sample by sample, from the start
                stream = mcap_messages(files, kind_of)
        for topic, recv_ns, raw in _guard(stream, bag):
            kind = kind_of[topic]
            res.messages += 1
            if res.messages % every == 0 and progress is not None:
                progress(res.messages / total)
            first = recv_ns if first is None else first
            last = recv_ns
            try:
                sample = decoders[kind](raw)
            except MalformedMessage as err:
                reject(kind, err)
                continue
            if clock == 'receive':
                if next_tick is None:
                    next_tick = recv_ns
                while next_tick <= recv_ns:
                    record(est.advance(next_tick))
                    next_tick += tick_ns
                handle(kind, sample, recv_ns)
                continue
            stamp = sample.stamp_ns
            seq += 1
            item = (stamp, 1 if kind == 'outputs' else 0, seq, kind, sample)
            if not buf or item > buf[-1]:
                buf.append(item)           # in stamp order already: the usual case
            else:
                bisect.insort(buf, item)    # out of order: sorted in (rare)
            newest = max(newest, stamp)
            while buf[0][0] < newest - SORT_WINDOW:
                t, _, _, k, s = buf.popleft()
                if queued and queued[0] + reorder <= t:
                    release(t)
                handle(k, s, t)
                if not reorder:
                    release(t)
        while buf:
            t, _, _, k, s = buf.popleft()
            release(t)
            handle(k, s, t)
            release(t)
        end = (max([est.time_ns or 0, *(queued or [0])]) if clock == 'stamp'
               else (next_tick or 0))
        flush = end + reorder + est.input_wait_ns + est.max_future_ns + NS
        while queued:
            record(est.advance(queued.popleft() + reorder))
        record(est.advance(flush))
        if tracker is not None:
            tracker.flush(res.measures)
    res.bag_seconds = 0.0 if first is None else (last - first) / NS
    res.wall_seconds = time.perf_counter() - t_start
    res.counters = {'processed': est.processed, 'input_gaps': est.input_gaps,
                    'duplicates_skipped': est.skipped_duplicates,
                    'open_loop_inputs': est.open_loop_inputs,
                    'nonfinite_resets': est.nonfinite_resets,
                    'outputs_dropped': est.dropped['outputs'],
                    'inputs_dropped': est.dropped['inputs']}
    return res


def rejection_line(res):
    """One line: the rejection counters, as the node reports them in /diagnostics."""
    total = sum(res.rejected.values())
    parts = [f'{t}.{r} {n}' for (t, r), n in sorted(res.rejected.items())]
    extra = [f'{k} {v}' for k, v in res.counters.items() if v and k != 'processed']
    return (f'{total} messages rejected' + (f' ({", ".join(parts)})' if parts else '')
            + (f'; {", ".join(extra)}' if extra else '')
            + (f'; last: {res.last_reject}' if total else ''))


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
