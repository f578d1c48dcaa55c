"""
The bag side of the CDR codec: ``sensor_msgs/JointState`` one by one or in blocks, without ROS.

One message (`decode_joint_state`, `encode_joint_state`) or a block of one
layout (`decode_joint_states`, `encode_joint_states`), and `encode_float64`;
checked against rosbags' own codec in the tests.  Used by the bag readers
and writers, because rosbags' generic deserialiser costs about 20 us a
message.  The layout itself (alignment, strings, where the arrays sit) is
`cdr`'s, shared with the nodes' pre-encoded messages (`templates`).  See
docs/replay.md and docs/codec.md.
"""

from __future__ import annotations

from collections.abc import Sequence

from beam_observer.recorded.cdr import (encode_float64, encode_joint_state, JointStateReader,
                                        JointStateSample, MalformedMessage, NS, parse_joint_state)
import numpy as np

__all__ = ['decode_joint_state', 'decode_joint_states', 'encode_float64', 'encode_joint_state',
           'encode_joint_states', 'FLOAT64', 'JOINT_STATE', 'JointStateDecoder',
           'JointStateSample', 'MalformedMessage', 'NS', 'typestore']

JOINT_STATE = 'sensor_msgs/msg/JointState'
FLOAT64 = 'std_msgs/msg/Float64'

_TYPESTORE = None


def typestore() -> object:
    """Return the Jazzy type store of rosbags (message definitions, RIHS01 hashes)."""
    global _TYPESTORE
    if _TYPESTORE is None:
        from rosbags.typesys import get_typestore, Stores
        _TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
    return _TYPESTORE


class JointStateDecoder(JointStateReader):
    """
    Decode ``sensor_msgs/JointState`` from a bag quickly (`cdr.JointStateReader`, learning).

    The name block of the last message that took the full decode is
    expected next: a message that carries it is decoded with a few unpacks,
    a byte compare and three aligned array copies (about 2 us).  The array
    counts are read and checked against the length for every message.
    Bytes in another encapsulation than little-endian CDR (big-endian CDR)
    go through rosbags' generic deserialiser.
    """

    def __init__(self) -> None:
        super().__init__(None, copy=True)

    def __call__(self, raw: bytes | memoryview) -> JointStateSample:
        """
        Return the `JointStateSample` of the serialised bytes `raw`.

        Raises
        ------
        MalformedMessage
            Bytes that do not hold a JointState (truncated, bad lengths).

        """
        buf = raw if isinstance(raw, bytes) else bytes(raw)
        if len(buf) >= 16 and (buf[0] != 0 or buf[1] != 1):
            return self._generic(buf)
        return super().__call__(buf)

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


def encode_joint_states(stamps_ns, names: Sequence[str], position=None, velocity=None,
                        effort=None, frame_id: str = '') -> list[bytes]:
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
    arrays = parse_joint_state(first).arrays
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


def decode_joint_states(rows) -> tuple | None:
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
        _, frame, names, _, _, arrays = parse_joint_state(head)
    except MalformedMessage:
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
