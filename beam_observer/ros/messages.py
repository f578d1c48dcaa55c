"""
Conversions between ROS messages and numpy arrays, with validation.

Samples travel as ``sensor_msgs/JointState``: outputs ``y`` in ``position``
(names ``body_displacement``, ``curvature_1``, ...), inputs ``u`` in
``effort`` (names ``body_force``, ``piezo_1``, ...), modal states ``xi`` in
``position`` and ``eta`` in ``velocity`` (names ``mode_1``, ...).  Time
stamps are handled as integer nanoseconds so that ordering and duplicate
detection are exact.

The validation (`read_vector`, `SampleError`, `cut`) is the core's,
`beam_observer.core.samples`, shared with the replay of a bag.
"""

from array import array

# the validation is the core's (shared with replay): re-exported for the nodes
from beam_observer.core.samples import (  # noqa: F401
    cut, describe_names, MAX_ABS, MAX_ECHO, MAX_ECHO_NAME, MAX_ECHO_NAMES, read_vector,
    SampleError)
from builtin_interfaces.msg import Time
import numpy as np
from sensor_msgs.msg import JointState


def stamp_to_ns(stamp):
    """``builtin_interfaces/Time`` to integer nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def ns_to_stamp(ns):
    """Integer nanoseconds to ``builtin_interfaces/Time``."""
    sec, nanosec = divmod(int(ns), 1_000_000_000)
    return Time(sec=sec, nanosec=nanosec)


def to_array(values):
    """Convert a float vector to ``array('d')``, the fast form for rosidl ``float64[]``."""
    out = array('d')
    out.frombytes(np.ascontiguousarray(values, dtype=float).tobytes())
    return out


def joint_state(stamp_ns, names, position=None, velocity=None, effort=None, frame_id=''):
    """Build a JointState with the given stamp (ns), names and arrays."""
    msg = JointState()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = frame_id
    msg.name = list(names)
    if position is not None:
        msg.position = to_array(position)
    if velocity is not None:
        msg.velocity = to_array(velocity)
    if effort is not None:
        msg.effort = to_array(effort)
    return msg


class JointStateWriter:
    """
    One reusable JointState with fixed names, filled in place for each publish.

    The hot path of a node that publishes at a high rate: the message, its
    name list and its ``float64[]`` arrays (``array('d')``, which rosidl
    stores without checking each value) are built once; `fill` writes the
    stamp and copies the vectors into the arrays through numpy views.
    ``publish`` serialises the message at once, so reusing it is safe.

    Parameters
    ----------
    names : sequence of str
        The names, in order.
    fields : sequence of {'position', 'velocity', 'effort'}
        The arrays that `fill` writes, in the order of its arguments.

    """

    def __init__(self, names, fields=('position',)):
        self.msg = JointState()
        self.msg.name = list(names)
        self._views = []
        for field in fields:
            setattr(self.msg, field, array('d', bytes(8 * len(names))))
            # a view of the array the message holds (the setter may have copied)
            self._views.append(np.frombuffer(getattr(self.msg, field), dtype=float))
        self._stamp = self.msg.header.stamp
        self._header = self.msg.header

    def fill(self, stamp_ns, *vectors, frame_id=''):
        """
        Write the stamp (ns), `frame_id` and one vector per field; return the message.

        Raises
        ------
        ValueError
            If a vector does not have one value per name.

        """
        self._stamp.sec, self._stamp.nanosec = divmod(int(stamp_ns), 1_000_000_000)
        self._header.frame_id = frame_id
        for view, values in zip(self._views, vectors):
            view[:] = values
        return self.msg
