"""
Pre-encoded CDR messages for the nodes' hot path: a fixed layout built once, values written in place.

A node that publishes the same message layout at every sample (the plant's
``outputs``, ``inputs``, ``true_state`` and ``/clock``, the observer's
``estimate``, the monitor's ``Float64`` topics, the controller's
``commands``) builds a template once: the encapsulation header, the
``frame_id``, the name list and the array lengths are encoded by the
package's one JointState encoder (`encode_joint_state`), and the stamp and
the arrays are numpy views into that buffer.  A publish writes the stamp and
the values through the views and hands ``bytes`` to ``Publisher.publish``
(rclpy accepts ``bytes``, not a writable buffer: that one copy of the buffer
is the only one).  Decoding the other way is `JointStateReader`: the name
block of the expected layout is compared as bytes (the fast path), and only
a message that differs gets the full decode and a specific reason.

All little-endian CDR with the 4-byte encapsulation header ``00 01 00 00``;
padding bytes are zero (rclpy's own serialiser leaves them uninitialised, so
the tests compare every byte that is not padding, and the decoded values).
"""

from __future__ import annotations

from collections.abc import Sequence
import struct

from beam_observer.recorded.codec import (
    _parse, encode_joint_state, JointStateSample, MalformedMessage, NS)
import numpy as np

HEADER = b'\x00\x01\x00\x00'
_U32 = struct.Struct('<I')


def _align(off: int, n: int) -> int:
    """Align `off` (absolute, the CDR body starting at byte 4) to `n`."""
    return 4 + ((off - 4 + n - 1) & ~(n - 1))


class _Stamped:
    """A buffer with the ``builtin_interfaces/Time`` at bytes 4..12 as numpy views."""

    def __init__(self, data: bytes, stamp_offset: int = 4):
        self.buffer = bytearray(data)
        self._sec = np.frombuffer(self.buffer, '<i4', 1, stamp_offset)
        self._nsec = np.frombuffer(self.buffer, '<u4', 1, stamp_offset + 4)

    def _stamp(self, stamp_ns: int) -> None:
        sec, nsec = divmod(int(stamp_ns), NS)
        if not -2 ** 31 <= sec < 2 ** 31:
            raise ValueError(f'stamp {stamp_ns} ns does not fit builtin_interfaces/Time')
        self._sec[0] = sec
        self._nsec[0] = nsec


class JointStateTemplate(_Stamped):
    """
    A ``sensor_msgs/JointState`` of one layout, encoded once; `fill` writes stamp and values.

    Parameters
    ----------
    names : sequence of str
        ``name`` (the same in every message).
    n_position, n_velocity, n_effort : int
        Lengths of the three arrays.
    frame_id : str
        ``header.frame_id`` (the estimate carries its status there: one
        template per status, see `TemplateSet`).

    Attributes
    ----------
    position, velocity, effort : ndarray
        Writable float64 views into the buffer (may be unaligned).

    """

    def __init__(self, names: Sequence[str], n_position: int = 0, n_velocity: int = 0,
                 n_effort: int = 0, frame_id: str = ''):
        self.names = tuple(names)
        self.frame_id = frame_id
        sizes = (int(n_position), int(n_velocity), int(n_effort))
        if min(sizes) < 0:
            raise ValueError(f'array lengths must be >= 0, got {sizes}')
        data = encode_joint_state(0, self.names, *(np.zeros(n) for n in sizes),
                                  frame_id=frame_id)
        super().__init__(data)
        *_, arrays = _parse(data)
        self.position, self.velocity, self.effort = (
            np.frombuffer(self.buffer, '<f8', n, off) if n else np.zeros(0)
            for off, n in arrays)

    def fill(self, stamp_ns: int, position=None, velocity=None, effort=None) -> bytes:
        """
        Write the stamp and the given arrays in place; return the message's bytes.

        Parameters
        ----------
        stamp_ns : int
            ``header.stamp`` (ns since the epoch of the clock).
        position, velocity, effort : array_like, optional
            Values of the template's lengths (an array not given keeps its
            previous values).

        Returns
        -------
        bytes
            The serialised message, for ``Publisher.publish``.

        Raises
        ------
        ValueError
            A length that differs from the template's.

        """
        self._stamp(stamp_ns)
        for view, values in ((self.position, position), (self.velocity, velocity),
                             (self.effort, effort)):
            if values is not None:
                view[...] = values         # numpy raises on a length mismatch
        return bytes(self.buffer)


class TemplateSet:
    """
    JointState templates of one layout, one per ``frame_id`` (a status), built on first use.

    Parameters
    ----------
    names, n_position, n_velocity, n_effort
        As for `JointStateTemplate`.
    frame_ids : sequence of str
        The statuses that may be published (a fixed set: a frame_id outside
        it is refused, so the set stays bounded).

    """

    def __init__(self, names: Sequence[str], n_position: int = 0, n_velocity: int = 0,
                 n_effort: int = 0, frame_ids: Sequence[str] = ('',)):
        self._layout = (tuple(names), n_position, n_velocity, n_effort)
        self._allowed = frozenset(frame_ids)
        self._templates: dict[str, JointStateTemplate] = {}

    def __getitem__(self, frame_id: str) -> JointStateTemplate:
        """Return the template of `frame_id`."""
        template = self._templates.get(frame_id)
        if template is None:
            if frame_id not in self._allowed:
                raise KeyError(f'frame_id {frame_id[:40]!r} is not one of {sorted(self._allowed)}')
            template = JointStateTemplate(*self._layout, frame_id=frame_id)
            self._templates[frame_id] = template
        return template


class Float64Template:
    """``std_msgs/Float64``: 4 header bytes, 4 padding bytes, the value."""

    def __init__(self):
        self.buffer = bytearray(HEADER + bytes(12))
        self.value = np.frombuffer(self.buffer, '<f8', 1, 8)

    def fill(self, value: float) -> bytes:
        """Return the bytes of a Float64 holding `value`."""
        self.value[0] = value
        return bytes(self.buffer)


class Float64MultiArrayTemplate:
    """
    ``std_msgs/Float64MultiArray`` with an empty layout (no dims, data_offset 0) and `n` values.

    The plant takes and the controller sends ``commands`` in this form.
    """

    def __init__(self, n: int):
        n = int(n)
        if n < 0:
            raise ValueError(f'length must be >= 0, got {n}')
        data = bytearray(HEADER + _U32.pack(0) + _U32.pack(0) + _U32.pack(n))
        if n:
            data.extend(bytes(_align(len(data), 8) - len(data)))
        self._offset = len(data)
        data.extend(bytes(8 * n))
        self.buffer = data
        self.data = np.frombuffer(self.buffer, '<f8', n, self._offset) if n else np.zeros(0)

    def fill(self, values) -> bytes:
        """Return the bytes of a Float64MultiArray holding `values` (the template's length)."""
        self.data[...] = values
        return bytes(self.buffer)


class ClockTemplate(_Stamped):
    """``rosgraph_msgs/Clock``: the header and one ``builtin_interfaces/Time``."""

    def __init__(self):
        super().__init__(HEADER + bytes(8))

    def fill(self, stamp_ns: int) -> bytes:
        """Return the bytes of a Clock at `stamp_ns`."""
        self._stamp(stamp_ns)
        return bytes(self.buffer)


def _check_header(buf, what: str, minimum: int) -> None:
    if len(buf) < minimum:
        raise MalformedMessage(f'{len(buf)} bytes, shorter than a {what}')
    if buf[0] != 0 or buf[1] != 1:
        kind = 'big-endian CDR' if buf[1] == 0 else f'encapsulation {bytes(buf[:2]).hex()}'
        raise MalformedMessage(f'{kind}: only little-endian CDR is read')


def decode_float64(buf) -> float:
    """
    Return the value of a serialised ``std_msgs/Float64``.

    Raises
    ------
    MalformedMessage
        Truncated, big-endian, or not 16 bytes.

    """
    _check_header(buf, 'Float64', 16)
    return struct.unpack_from('<d', buf, 8)[0]


def decode_clock(buf) -> int:
    """Return the time (ns) of a serialised ``rosgraph_msgs/Clock``."""
    _check_header(buf, 'Clock', 12)
    sec, nsec = struct.unpack_from('<iI', buf, 4)
    if nsec >= NS:
        raise MalformedMessage(f'nanosec {nsec} >= 1e9')
    return sec * NS + nsec


def decode_float64_multi_array(buf) -> np.ndarray:
    """
    Return ``data`` of a serialised ``std_msgs/Float64MultiArray`` (a read-only view).

    The layout (dims, data_offset) is skipped after its lengths are
    checked; commands carry none.

    Raises
    ------
    MalformedMessage
        Truncated, big-endian, or a length that runs past the end.

    """
    _check_header(buf, 'Float64MultiArray', 16)
    try:
        (dims,) = _U32.unpack_from(buf, 4)
        off = 8
        if dims > len(buf):
            raise MalformedMessage(f'{dims} dims in {len(buf)} bytes')
        for _ in range(dims):
            off = _align(off, 4)
            (n,) = _U32.unpack_from(buf, off)       # label
            if n < 1 or off + 4 + n > len(buf):
                raise MalformedMessage('a dim label runs past the end')
            off = _align(off + 4 + n, 4) + 8         # size, stride
        off = _align(off, 4) + 4                     # data_offset
        (count,) = _U32.unpack_from(buf, off)
        off += 4
        if count:
            off = _align(off, 8)
        if off + 8 * count > len(buf):
            raise MalformedMessage(f'data of {count} values runs past the end')
    except struct.error as err:
        raise MalformedMessage(f'truncated ({err})') from None
    return np.frombuffer(buf, '<f8', count, off) if count else np.zeros(0)


class JointStateReader:
    """
    Decode ``sensor_msgs/JointState`` of an expected name list with a byte-compare fast path.

    Parameters
    ----------
    names : sequence of str
        The names the topic must carry, in order.

    Notes
    -----
    The name block (count and strings) of the expected list is encoded
    once.  A message whose block compares equal as bytes, at the place its
    ``frame_id`` length puts it, is decoded by reading the three array
    counts after it (each checked against the message's length, every time)
    and taking numpy views.  Anything else goes through the full decode
    (`_parse`), whose names the caller's validation then reports
    specifically (wrong names, order, duplicates).
    """

    def __init__(self, names: Sequence[str]):
        self.names = list(names)
        block = bytearray()
        # encoded at body offset 0 (absolute 4): a name block starts 4-aligned and its
        # internal padding depends only on the lengths, so the bytes are position-free
        block.extend(_U32.pack(len(self.names)))
        for name in self.names:
            data = name.encode('utf-8') + b'\x00'
            block.extend(bytes((-len(block)) % 4))
            block.extend(_U32.pack(len(data)))
            block.extend(data)
        self._block = bytes(block)
        self.fast = 0
        self.slow = 0

    def __call__(self, buf) -> JointStateSample:
        """
        Return the `JointStateSample` of `buf` (bytes from a raw take or a bag).

        Raises
        ------
        MalformedMessage
            Truncated, big-endian, or lengths that run past the end.

        """
        _check_header(buf, 'JointState header', 16)
        try:
            sec, nsec, flen = struct.unpack_from('<iII', buf, 4)
            if flen < 1 or 16 + flen > len(buf):
                raise MalformedMessage('frame_id runs past the end')
            start = _align(16 + flen, 4)
            end = start + len(self._block)
            if buf[start:end] == self._block:
                arrays = []
                off = end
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
                self.fast += 1
                frame = bytes(buf[16:15 + flen]).decode('utf-8', 'replace')
                names = self.names
                stamp = sec * NS + nsec
            else:
                self.slow += 1
                stamp, frame, names, _, _, arrays = _parse(buf)
        except struct.error as err:
            raise MalformedMessage(f'truncated ({err})') from None
        pos, vel, eff = (np.frombuffer(buf, '<f8', n, off) if n else np.zeros(0)
                         for off, n in arrays)
        return JointStateSample(stamp, frame, names, pos, vel, eff)
