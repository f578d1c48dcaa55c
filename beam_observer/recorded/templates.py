"""
Pre-encoded CDR messages for the hot path: a fixed layout built once, values written in place.

A node that publishes the same layout at every sample (the plant's
``outputs``, ``inputs``, ``true_state`` and ``/clock``, the observer's
``estimate``, the monitor's ``Float64`` topics, the controller's
``commands``) builds a template once: the encapsulation header, the
``frame_id``, the name list and the array lengths are encoded by the
package's one encoder (`cdr`), and the stamp and the arrays are numpy views
into that buffer.  A publish writes the stamp and the values in place and
hands ``bytes`` to ``Publisher.publish`` (rclpy accepts ``bytes``, not a
writable buffer: that copy of the buffer is the only one).  A topic whose
``header.frame_id`` carries a status (the observer's ``estimate``, the
controller's ``commands_stamped``) gets one template per status
(`TemplateSet`).  Decoding the other way is `JointStateReader` (a fast path
on the expected name block) and the ``decode_*`` functions; all of it lives
in `cdr`, re-exported here.  See docs/codec.md.
"""

from __future__ import annotations

from collections.abc import Sequence
import struct

from beam_observer.recorded.cdr import (
    decode_clock, decode_float64, decode_float64_multi_array, encode_clock, encode_float64,
    encode_float64_multi_array, encode_joint_state, JointStateReader, JointStateSample,
    MalformedMessage, NS, parse_float64_multi_array, parse_joint_state, TIME)
import numpy as np

__all__ = ['ClockTemplate', 'decode_clock', 'decode_float64', 'decode_float64_multi_array',
           'Float64MultiArrayTemplate', 'Float64Template', 'JointStateReader',
           'JointStateSample', 'JointStateTemplate', 'MalformedMessage', 'TemplateSet']


def _put(view: np.ndarray, values, what: str) -> None:
    """Copy `values` into `view`: exactly its length (numpy alone would broadcast one value)."""
    if len(values) != len(view):
        raise ValueError(f'{what}: {len(values)} values, the template holds {len(view)}')
    view[:] = values


class _Template:
    """
    The bytes of one message in a preallocated store, with numpy views on its fields.

    The message sits at byte 4 of an array numpy allocated (16-byte
    aligned), so the CDR body (byte 4 of the message) sits at byte 8 and
    every ``float64`` of it is 8-byte aligned in memory: writes through the
    views are aligned.
    """

    def __init__(self, data: bytes):
        self._store = np.zeros(len(data) + 4, np.uint8)
        self.buffer = self._store[4:]
        self.buffer[:] = np.frombuffer(data, np.uint8)

    def _f64(self, off: int, n: int) -> np.ndarray:
        """Return the writable float64 view of `n` values at message byte `off`."""
        return self.buffer[off:off + 8 * n].view('<f8')

    def _stamp(self, stamp_ns: int) -> None:
        sec, nsec = divmod(int(stamp_ns), NS)
        try:
            TIME.pack_into(self.buffer, 4, sec, nsec)
        except struct.error:
            raise ValueError(f'stamp {stamp_ns} ns does not fit builtin_interfaces/Time') \
                from None

    def tobytes(self) -> bytes:
        """Return the message as it stands (what `fill` returns)."""
        return self.buffer.tobytes()


class JointStateTemplate(_Template):
    """
    A ``sensor_msgs/JointState`` of one layout, encoded once; `fill` writes stamp and values.

    Parameters
    ----------
    names : sequence of str
        ``name`` (the same in every message).
    n_position, n_velocity, n_effort : int
        Lengths of the three arrays.
    frame_id : str
        ``header.frame_id`` (fixed; a topic whose frame_id carries a status
        uses one template per status, `TemplateSet`).

    Attributes
    ----------
    position, velocity, effort : ndarray
        Writable, aligned float64 views into the message: writing into them
        and calling ``fill(stamp)`` publishes without any other copy.

    Raises
    ------
    ValueError
        A negative length.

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
        arrays = parse_joint_state(data).arrays
        self.position, self.velocity, self.effort = (self._f64(off, n) for off, n in arrays)

    def fill(self, stamp_ns: int, position=None, velocity=None, effort=None) -> bytes:
        """
        Write the stamp and the given arrays in place; return the message's bytes.

        Parameters
        ----------
        stamp_ns : int
            ``header.stamp`` (ns since the epoch of the clock).
        position, velocity, effort : array_like, optional
            Values of the template's lengths; an array not given keeps what
            its view holds (written there directly, or by the last fill).

        Returns
        -------
        bytes
            The serialised message, for ``Publisher.publish``.

        Raises
        ------
        ValueError
            A length that differs from the template's, or a stamp outside
            ``builtin_interfaces/Time``.

        """
        self._stamp(stamp_ns)
        if position is not None:
            _put(self.position, position, 'position')
        if velocity is not None:
            _put(self.velocity, velocity, 'velocity')
        if effort is not None:
            _put(self.effort, effort, 'effort')
        return self.buffer.tobytes()


class TemplateSet:
    """
    JointState templates of one layout, one per ``header.frame_id`` (a status), built at once.

    Parameters
    ----------
    names, n_position, n_velocity, n_effort
        As for `JointStateTemplate`.
    frame_ids : sequence of str
        The statuses that may be published (``core.estimator.STATUSES`` for
        the estimate; ``command`` and the ``zero: ...`` reasons for
        ``commands_stamped``).  A fixed set: another frame_id is refused.

    Notes
    -----
    Each template keeps its own arrays: fill every array on a status
    change (`fill` does, given them all).


    """

    def __init__(self, names: Sequence[str], n_position: int = 0, n_velocity: int = 0,
                 n_effort: int = 0, frame_ids: Sequence[str] = ('',)):
        self.templates = {frame: JointStateTemplate(names, n_position, n_velocity, n_effort,
                                                    frame_id=frame)
                          for frame in frame_ids}

    def __getitem__(self, frame_id: str) -> JointStateTemplate:
        """
        Return the template of `frame_id`.

        Raises
        ------
        KeyError
            A frame_id that is not one of the set's.

        """
        try:
            return self.templates[frame_id]
        except KeyError:
            raise KeyError(f'frame_id {frame_id[:40]!r} is not one of '
                           f'{sorted(self.templates)}') from None

    def fill(self, frame_id: str, stamp_ns: int, position=None, velocity=None,
             effort=None) -> bytes:
        """Return the bytes of the message with status `frame_id` (`JointStateTemplate.fill`)."""
        return self[frame_id].fill(stamp_ns, position, velocity, effort)


class Float64Template(_Template):
    """
    ``std_msgs/Float64``: the header and the value.

    Attributes
    ----------
    value : ndarray, shape (1,)
        The writable view of the value.

    """

    def __init__(self):
        super().__init__(encode_float64(0.0))
        self.value = self._f64(4, 1)

    def fill(self, value: float) -> bytes:
        """Return the bytes of a Float64 holding `value`."""
        self.value[0] = value
        return self.buffer.tobytes()


class Float64MultiArrayTemplate(_Template):
    """
    ``std_msgs/Float64MultiArray`` with an empty layout (no dims, data_offset 0) and `n` values.

    The controller sends, and the plant takes, ``commands`` in this form.

    Parameters
    ----------
    n : int
        Length of ``data``.

    Attributes
    ----------
    data : ndarray, shape (n,)
        The writable view of ``data``.

    Raises
    ------
    ValueError
        A negative length.

    """

    def __init__(self, n: int):
        n = int(n)
        if n < 0:
            raise ValueError(f'length must be >= 0, got {n}')
        data = encode_float64_multi_array(np.zeros(n))
        super().__init__(data)
        self.data = self._f64(*parse_float64_multi_array(data).data)

    def fill(self, values) -> bytes:
        """
        Return the bytes of a Float64MultiArray holding `values` (the template's length).

        Raises
        ------
        ValueError
            A length that differs from the template's.

        """
        _put(self.data, values, 'data')
        return self.buffer.tobytes()


class ClockTemplate(_Template):
    """``rosgraph_msgs/Clock``: the header and one ``builtin_interfaces/Time``."""

    def __init__(self):
        super().__init__(encode_clock(0))

    def fill(self, stamp_ns: int) -> bytes:
        """
        Return the bytes of a Clock at `stamp_ns`.

        Raises
        ------
        ValueError
            A time outside ``builtin_interfaces/Time``.

        """
        self._stamp(stamp_ns)
        return self.buffer.tobytes()
