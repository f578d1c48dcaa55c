"""
Where a CDR message's padding bytes are, walked field by field from the message's values.

The independent side of the codec tests: the rule of plain CDR (each
primitive aligned to its size, counted from the end of the 4-byte
encapsulation header) applied to the fields of each type in order, written
here again from the message definitions, not taken from
``beam_observer.recorded.cdr``.  rclpy's serialiser leaves these bytes
uninitialised, so a byte-for-byte comparison with it masks them.
"""

import numpy as np


class Walk:
    """The body offset and the padding positions (absolute) so far."""

    def __init__(self):
        self.off = 0
        self.pads = []

    def primitive(self, size, count=1):
        for _ in range(count):
            pad = -self.off % size
            self.pads += range(4 + self.off, 4 + self.off + pad)
            self.off += pad + size

    def string(self, text):
        self.primitive(4)
        self.off += len(text.encode('utf-8')) + 1

    def doubles(self, n):
        self.primitive(4)
        self.primitive(8, n)

    @property
    def end(self):
        return 4 + self.off


def joint_state(frame_id, names, n_position, n_velocity, n_effort):
    """Return ``(length, padding positions)`` of a ``sensor_msgs/JointState``."""
    w = Walk()
    w.primitive(4, 2)                 # header.stamp: int32 sec, uint32 nanosec
    w.string(frame_id)
    w.primitive(4)                    # name: count
    for name in names:
        w.string(name)
    for n in (n_position, n_velocity, n_effort):
        w.doubles(n)
    return w.end, w.pads


def float64_multi_array(dims, n):
    """Return ``(length, padding positions)`` of a ``std_msgs/Float64MultiArray``."""
    w = Walk()
    w.primitive(4)                    # layout.dim: count
    for label, _, _ in dims:
        w.string(label)
        w.primitive(4, 2)             # size, stride
    w.primitive(4)                    # layout.data_offset
    w.doubles(n)
    return w.end, w.pads


def float64():
    """Return ``(length, padding positions)`` of a ``std_msgs/Float64``."""
    w = Walk()
    w.primitive(8)
    return w.end, w.pads


def clock():
    """Return ``(length, padding positions)`` of a ``rosgraph_msgs/Clock``."""
    w = Walk()
    w.primitive(4, 2)
    return w.end, w.pads


def masked(data, length, pads):
    """Return the first `length` bytes of `data` as uint8 with the padding bytes zeroed."""
    out = np.frombuffer(bytes(data[:length]), np.uint8).copy()
    out[np.asarray(pads, dtype=np.intp)] = 0
    return out
