"""
The CDR codec of ``sensor_msgs/JointState`` (and ``std_msgs/Float64``), without ROS.

Little-endian CDR, one message (`decode_joint_state`, `encode_joint_state`)
or a block of one layout (`decode_joint_states`, `encode_joint_states`);
checked against rosbags' own codec in the tests.  Used by the bag readers
and writers and by the nodes' hot path, because rosbags' generic
deserialiser costs about 20 us a message.  See docs/replay.md.
"""

from dataclasses import dataclass
import struct

import numpy as np

NS = 1_000_000_000
JOINT_STATE = 'sensor_msgs/msg/JointState'
FLOAT64 = 'std_msgs/msg/Float64'

_TYPESTORE = None


def typestore():
    """Return the Jazzy type store of rosbags (message definitions, RIHS01 hashes)."""
    global _TYPESTORE
    if _TYPESTORE is None:
        from rosbags.typesys import get_typestore, Stores
        _TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
    return _TYPESTORE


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


def _count_offsets(names_end, arrays):
    """Return where the counts of the three arrays sit (`_parse`'s ``names_end``, ``arrays``)."""
    out, off = [], names_end
    for _, n in arrays:
        at = _align(off, 4)
        out.append(at)
        off = at + 4
        if n:
            off = _align(off, 8) + 8 * n
    return out


class JointStateDecoder:
    """
    Decode little-endian CDR ``sensor_msgs/JointState`` quickly.

    The layout of the last message (names and array offsets) is kept: a
    message of the same length, frame length, name bytes and array counts
    is decoded with two unpacks and three ``frombuffer`` views (about 2 us).
    The counts are compared too, so a message that keeps the length and the
    names but declares another count is parsed afresh (and refused if its
    arrays run past the end), as a fresh decoder and rosbags do.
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
                    and buf[key[2]:key[3]] == key[4] \
                    and all(buf[at:at + 4] == count for at, count in key[7]):
                names, arrays = key[5], key[6]
                stamp = sec * NS + nsec
                frame = buf[16:15 + flen].decode('utf-8', 'replace') if flen > 1 else ''
            else:
                stamp, frame, names, start, end, arrays = _parse(buf)
                counts = [(at, buf[at:at + 4]) for at in _count_offsets(end, arrays)]
                self._key = (len(buf), flen, start, end, buf[start:end], names, arrays, counts)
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

