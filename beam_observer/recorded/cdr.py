"""
The CDR layout of the package's hot messages, without ROS: the one place that knows it.

Little-endian plain CDR (XCDR1) with the 4-byte encapsulation header
``00 01 00 00``, as rmw_fastrtps and rosbag2 write it: each primitive is
aligned to its size counted from the end of that header, a string is a
``uint32`` length (NUL included) and its bytes, a sequence a ``uint32`` count
and its elements.  This module holds the alignment, the strings, the
``sensor_msgs/JointState`` layout (`parse_joint_state`, `encode_joint_state`)
and `JointStateReader`, the decoder with a byte-compare fast path on the
name block; `codec` (bags) and `templates` (the nodes' pre-encoded messages)
are built on it and parse nothing themselves.  See docs/codec.md.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
import struct
from typing import NamedTuple

import numpy as np

NS = 1_000_000_000
#: The encapsulation header of little-endian plain CDR.
HEADER = b'\x00\x01\x00\x00'
U32 = struct.Struct('<I')
#: ``builtin_interfaces/Time``: int32 sec, uint32 nanosec.
TIME = struct.Struct('<iI')
_HEAD = struct.Struct('<iII')          # a Header: stamp, then the frame_id's length
_EMPTY = np.zeros(0)
_EMPTY.flags.writeable = False


class MalformedMessage(ValueError):
    """
    Serialised bytes that are not the expected message; ``reason`` is ``malformed``.

    ``detail`` says why in one line (truncated, big-endian, a length that
    runs past the end).
    """

    reason = 'malformed'

    def __init__(self, detail: str):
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


def align(off: int, n: int) -> int:
    """Return `off` (absolute, the CDR body starting at byte 4) rounded up to a multiple of `n`."""
    return 4 + ((off - 4 + n - 1) & ~(n - 1))


def check_encapsulation(buf: bytes, what: str, minimum: int) -> None:
    """
    Refuse `buf` unless it is at least `minimum` bytes of little-endian plain CDR.

    Raises
    ------
    MalformedMessage
        Shorter than `minimum` (naming `what`), big-endian CDR, or another
        encapsulation (parameter lists, XCDR2), named by its two bytes.

    """
    if len(buf) < minimum:
        raise MalformedMessage(f'{len(buf)} bytes, shorter than a {what}')
    if buf[0] != 0 or buf[1] != 1:
        kind = ('big-endian CDR' if buf[0] == 0 and buf[1] == 0
                else f'encapsulation 0x{bytes(buf[:2]).hex()}')
        raise MalformedMessage(f'{kind}: only little-endian CDR (0x0001) is read')


def put_string(out: bytearray, text: str) -> None:
    """Append the CDR string `text` (padding, length, UTF-8 bytes, NUL) to `out`."""
    data = text.encode('utf-8') + b'\x00'
    out += bytes(align(len(out), 4) - len(out))
    out += U32.pack(len(data))
    out += data


def put_f64_sequence(out: bytearray, values) -> None:
    """Append the CDR ``float64[]`` `values` (padding, count, padding, values) to `out`."""
    values = np.ascontiguousarray(values, dtype='<f8').ravel()
    out += bytes(align(len(out), 4) - len(out))
    out += U32.pack(values.size)
    if values.size:
        out += bytes(align(len(out), 8) - len(out))
        out += values.tobytes()


def read_string(buf: bytes, off: int, what: str) -> tuple[str, int]:
    """
    Return the CDR string at `off` (aligned here) and the offset after it.

    Raises
    ------
    MalformedMessage
        A zero length (no NUL) or bytes that run past the end.
    struct.error
        Fewer than 4 bytes left for the length.

    """
    off = align(off, 4)
    (n,) = U32.unpack_from(buf, off)
    if n < 1 or off + 4 + n > len(buf):
        raise MalformedMessage(f'{what} runs past the end' if n else f'{what} has length 0')
    return bytes(buf[off + 4:off + 3 + n]).decode('utf-8', 'replace'), off + 4 + n


def name_block(names: Sequence[str]) -> tuple[bytes, np.ndarray]:
    """
    Return the bytes of ``name`` (a ``string[]``: the count, the strings) and their padding mask.

    A name block starts at a 4-aligned offset and holds only 4-aligned
    fields, so these bytes are the same wherever the block sits in a message
    (the fast path of `JointStateReader` compares them as they are).

    Returns
    -------
    block : bytes
        The block, padding zero.
    mask : ndarray of uint8
        0xff at each byte of the block that is data, 0 at each padding byte
        (which rclpy's serialiser leaves uninitialised).

    """
    out = bytearray(HEADER)
    out += U32.pack(len(names))
    pads = []
    for name in names:
        pads.extend(range(len(out), align(len(out), 4)))
        put_string(out, name)
    mask = np.full(len(out) - 4, 0xff, np.uint8)
    mask[np.asarray(pads, dtype=np.intp) - 4] = 0
    return bytes(out[4:]), mask


_unpack_u32 = U32.unpack_from


def read_arrays(buf: bytes, off: int) -> tuple[tuple[int, int], tuple[int, int], tuple[int, int]]:
    """
    Locate the three ``float64[]`` of a JointState, starting at `off` (after ``name``).

    Returns
    -------
    tuple of (int, int)
        ``(offset, count)`` of ``position``, ``velocity`` and ``effort``.

    Raises
    ------
    MalformedMessage
        An array that runs past the end.
    struct.error
        Bytes that end before a count.

    """
    size = len(buf)
    out = []
    for _ in range(3):
        off += -off % 4                  # 4 divides the body's start: absolute = relative
        (n,) = _unpack_u32(buf, off)
        off += 4
        if n:
            off += (4 - off) % 8         # 8-aligned from the body's start (byte 4)
            if off + 8 * n > size:
                raise MalformedMessage(f'an array of {n} values runs past the end')
        out.append((off, n))
        off += 8 * n
    return tuple(out)


class JointStateLayout(NamedTuple):
    """A parsed JointState: its values and where its blocks sit (`parse_joint_state`)."""

    stamp_ns: int
    frame_id: str
    names: list
    names_start: int                   # the name block is buf[names_start:names_end]
    names_end: int
    arrays: tuple                      # `read_arrays`


def parse_joint_state(buf: bytes) -> JointStateLayout:
    """
    Parse little-endian CDR ``sensor_msgs/JointState`` bytes (the header is not checked here).

    Raises
    ------
    MalformedMessage
        Truncated, or a length (frame_id, the names, a name, an array) that
        runs past the end.

    """
    try:
        if len(buf) < 16:
            raise MalformedMessage(f'{len(buf)} bytes, shorter than a JointState header')
        sec, nsec, _ = _HEAD.unpack_from(buf, 4)
        frame, off = read_string(buf, 12, 'frame_id')
        names_start = off = align(off, 4)
        (count,) = U32.unpack_from(buf, off)
        off += 4
        if 4 * count > len(buf) - off:
            raise MalformedMessage(f'{count} names run past the end of {len(buf)} bytes')
        names = []
        for _ in range(count):
            name, off = read_string(buf, off, 'a name')
            names.append(name)
        arrays = read_arrays(buf, off)
    except struct.error as err:
        raise MalformedMessage(f'truncated ({err})') from None
    return JointStateLayout(sec * NS + nsec, frame, names, names_start, off, arrays)


def encode_joint_state(stamp_ns: int, names: Sequence[str], position=(), velocity=(), effort=(),
                       frame_id: str = '') -> bytes:
    """
    Serialise a ``sensor_msgs/JointState`` to little-endian CDR bytes (padding zero).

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

    Raises
    ------
    ValueError
        A stamp outside ``builtin_interfaces/Time`` (int32 seconds).

    """
    out = bytearray(HEADER)
    out += pack_time(stamp_ns)
    put_string(out, frame_id)
    out += bytes(align(len(out), 4) - len(out))
    out += name_block(names)[0]
    for values in (position, velocity, effort):
        put_f64_sequence(out, values)
    return bytes(out)


def pack_time(stamp_ns: int) -> bytes:
    """
    Return the 8 bytes of ``builtin_interfaces/Time`` at `stamp_ns` (ns).

    Raises
    ------
    ValueError
        Seconds outside int32.

    """
    sec, nsec = divmod(int(stamp_ns), NS)
    if not -2 ** 31 <= sec < 2 ** 31:
        raise ValueError(f'stamp {stamp_ns} ns does not fit builtin_interfaces/Time')
    return TIME.pack(sec, nsec)


class JointStateReader:
    """
    Decode ``sensor_msgs/JointState`` with a byte-compare fast path on the name block.

    Parameters
    ----------
    names : sequence of str, optional
        The names the topic must carry, in order: their block is encoded
        once.  None (the bag readers): the names of the last message that
        took the full decode are expected next.
    copy : bool
        False: the arrays are read-only numpy views on the given bytes
        (unaligned: a CDR ``float64[]`` sits at 4 mod 8 of the message).
        True: each array is its own aligned copy (a bytes slice), which
        costs a copy and makes later copies of it several times cheaper.

    Attributes
    ----------
    fast, masked, slow : int
        How many messages took each path: the name block equal as bytes,
        equal but for its padding bytes, or the full decode.

    Notes
    -----
    A message whose name block compares equal, at the place its
    ``frame_id`` length puts it, is decoded by reading the three array
    counts after the block (each checked against the message's length,
    every time) and taking views.  The block is compared as bytes first and,
    when that fails, once more with its padding bytes masked: rclpy's own
    serialiser (and so a typed publisher) leaves padding uninitialised, and
    a short name is followed by padding.  Anything else takes the full
    decode (`parse_joint_state`), whose names the caller's validation then
    reports specifically (wrong names, order, duplicates).  Only
    little-endian CDR is read: anything else is refused
    (`check_encapsulation`).


    """

    def __init__(self, names: Sequence[str] | None = None, copy: bool = False):
        self._learn = names is None
        self._copy = copy
        self.names = None
        self._block = None
        if names is not None:
            self._expect(list(names))
        self.fast = 0
        self.masked = 0
        self.slow = 0

    def _expect(self, names: list) -> None:
        self.names = names
        self._block, mask = name_block(names)
        padded = not mask.all()
        self._mask = mask if padded else None
        self._scratch = np.empty_like(mask) if padded else None

    def _equal_but_padding(self, buf: bytes, start: int) -> bool:
        if self._mask is None or start + len(self._mask) > len(buf):
            return False
        got = np.frombuffer(buf, np.uint8, len(self._mask), start)
        np.bitwise_and(got, self._mask, out=self._scratch)
        return self._scratch.tobytes() == self._block

    def __call__(self, raw: bytes | memoryview) -> JointStateSample:
        """
        Return the `JointStateSample` of `raw` (bytes from a raw take or a bag).

        Raises
        ------
        MalformedMessage
            Truncated, not little-endian CDR, or lengths that run past the end.

        """
        buf = raw if isinstance(raw, bytes) else bytes(raw)
        check_encapsulation(buf, 'JointState header', 16)
        try:
            sec, nsec, flen = _HEAD.unpack_from(buf, 4)
            start = align(16 + flen, 4)
            block = self._block
            fast = False
            if block is not None and flen >= 1:
                # False when the block would run past the end
                if buf.startswith(block, start):
                    fast = True
                    self.fast += 1
                elif self._equal_but_padding(buf, start):
                    fast = True
                    self.masked += 1
            if fast:
                arrays = read_arrays(buf, start + len(block))
                frame = buf[16:15 + flen].decode('utf-8', 'replace') if flen > 1 else ''
                names = self.names
                stamp = sec * NS + nsec
            else:
                self.slow += 1
                stamp, frame, names, start, end, arrays = parse_joint_state(buf)
                if self._learn and names != self.names:
                    self._expect(names)
        except struct.error as err:
            raise MalformedMessage(f'truncated ({err})') from None
        if self._copy:
            pos, vel, eff = (np.frombuffer(buf[off:off + 8 * n], '<f8') if n else _EMPTY
                             for off, n in arrays)
        else:
            pos, vel, eff = (np.frombuffer(buf, '<f8', n, off) if n else _EMPTY
                             for off, n in arrays)
        return JointStateSample(stamp, frame, names, pos, vel, eff)


# std_msgs/Float64: the header and the value (body offset 0 is 8-aligned).
FLOAT64_SIZE = 12
_F64 = struct.Struct('<d')


def encode_float64(value: float) -> bytes:
    """Serialise a ``std_msgs/Float64`` (12 bytes: the header, the value)."""
    return HEADER + _F64.pack(value)


def decode_float64(buf: bytes) -> float:
    """
    Return the value of a serialised ``std_msgs/Float64``.

    Raises
    ------
    MalformedMessage
        Shorter than 12 bytes, or not little-endian CDR.

    """
    check_encapsulation(buf, 'Float64 (12 bytes)', FLOAT64_SIZE)
    return _F64.unpack_from(buf, 4)[0]


# rosgraph_msgs/Clock: the header and one builtin_interfaces/Time.
CLOCK_SIZE = 12


def encode_clock(stamp_ns: int) -> bytes:
    """Serialise a ``rosgraph_msgs/Clock`` at `stamp_ns` (ns)."""
    return HEADER + pack_time(stamp_ns)


def decode_clock(buf: bytes) -> int:
    """
    Return the time (ns) of a serialised ``rosgraph_msgs/Clock``.

    Raises
    ------
    MalformedMessage
        Shorter than 12 bytes, not little-endian CDR, or nanoseconds of 1e9
        or more.

    """
    check_encapsulation(buf, 'Clock (12 bytes)', CLOCK_SIZE)
    sec, nsec = TIME.unpack_from(buf, 4)
    if nsec >= NS:
        raise MalformedMessage(f'clock nanosec {nsec} >= 1e9')
    return sec * NS + nsec


class MultiArray(NamedTuple):
    """A parsed ``std_msgs/Float64MultiArray``: its layout and where its data sits."""

    dims: list                         # (label, size, stride) of each MultiArrayDimension
    data_offset: int
    data: tuple[int, int]              # (offset, count) of ``data``


def encode_float64_multi_array(values, dims: Sequence[tuple[str, int, int]] = (),
                               data_offset: int = 0) -> bytes:
    """
    Serialise a ``std_msgs/Float64MultiArray``.

    Parameters
    ----------
    values : array_like
        ``data``.
    dims : sequence of (str, int, int)
        ``layout.dim``: label, size and stride of each dimension (the
        package sends none).
    data_offset : int
        ``layout.data_offset``.

    """
    out = bytearray(HEADER)
    out += U32.pack(len(dims))
    for label, size, stride in dims:
        put_string(out, label)
        out += bytes(align(len(out), 4) - len(out))
        out += struct.pack('<II', size, stride)
    out += bytes(align(len(out), 4) - len(out))
    out += U32.pack(data_offset)
    put_f64_sequence(out, values)
    return bytes(out)


def parse_float64_multi_array(buf: bytes) -> MultiArray:
    """
    Parse a serialised ``std_msgs/Float64MultiArray``.

    Raises
    ------
    MalformedMessage
        Shorter than an empty one (16 bytes), not little-endian CDR, or a
        length (the dims, a label, the data) that runs past the end.

    """
    check_encapsulation(buf, 'Float64MultiArray (16 bytes)', 16)
    try:
        (count,) = U32.unpack_from(buf, 4)
        off = 8
        if 12 * count > len(buf) - off:
            raise MalformedMessage(f'{count} dims run past the end of {len(buf)} bytes')
        dims = []
        for _ in range(count):
            label, off = read_string(buf, off, 'a dim label')
            off = align(off, 4)
            size, stride = struct.unpack_from('<II', buf, off)
            dims.append((label, size, stride))
            off += 8
        off = align(off, 4)
        (data_offset,) = U32.unpack_from(buf, off)
        (n,) = U32.unpack_from(buf, off + 4)
        off += 8
        if n:
            off = align(off, 8)
            if off + 8 * n > len(buf):
                raise MalformedMessage(f'data of {n} values runs past the end')
    except struct.error as err:
        raise MalformedMessage(f'truncated ({err})') from None
    return MultiArray(dims, data_offset, (off, n))


#: Most ``layout.dim`` entries `decode_float64_multi_array` reads (the commands carry none):
#: a 16 MB message of a million empty ones took 2.2 s to parse in the plant's callback.
MAX_DIMS = 32


def decode_float64_multi_array(buf: bytes) -> np.ndarray:
    """
    Return ``data`` of a serialised ``std_msgs/Float64MultiArray`` (a read-only view).

    The layout is checked (`parse_float64_multi_array`) and dropped: the
    package's commands carry none.

    Raises
    ------
    MalformedMessage
        As `parse_float64_multi_array`, and a layout of more than
        `MAX_DIMS` dims (refused before they are read).

    """
    check_encapsulation(buf, 'Float64MultiArray (16 bytes)', 16)
    (count,) = U32.unpack_from(buf, 4)
    if count > MAX_DIMS:
        raise MalformedMessage(f'a layout of {count} dims: at most {MAX_DIMS} are read (the '
                               'commands carry none)')
    off, n = parse_float64_multi_array(buf).data
    return np.frombuffer(buf, '<f8', n, off) if n else _EMPTY
