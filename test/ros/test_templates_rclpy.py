"""
The one CDR codec of the hot messages against rclpy's own serialiser (issue 22.1).

``rclpy.serialization.serialize_message`` leaves the padding bytes
uninitialised and returns a few bytes past the message for some JointStates
(up to 12 here: it sizes the buffer before it aligns), so the comparison is
of the first ``len(ours)`` bytes with the padding masked, the positions
walked from the message definition (test/cdr_oracle.py); the decoded values
are compared too, both ways: our decoder on rclpy's bytes, and
``deserialize_message`` on ours.  The ROS-free half is test/test_templates.py.
"""

from beam_observer.recorded import cdr, codec, templates
from beam_observer.recorded.cdr import NS
import cdr_oracle
from hypothesis import example, given, settings, strategies as st
from hypothesis.extra.numpy import arrays
import numpy as np
from rclpy.serialization import deserialize_message, serialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, Float64MultiArray, MultiArrayDimension

name = st.text(st.sampled_from('ab_9\u00e9\u4e2d'), max_size=17)
frame = st.text(st.sampled_from('xy: \u00e9'), max_size=13)
# NaN as rclpy keeps it: a Python float through a C double (quiet NaNs, either sign)
values = arrays(np.float64, st.integers(0, 70),
                elements=st.floats(allow_nan=True, allow_infinity=True, width=64))
stamp = st.integers(-2 ** 31 * NS, 2 ** 31 * NS - 1)


def same(a, b):
    np.testing.assert_array_equal(np.asarray(a, float), np.asarray(b, float))


def same_bytes_but_padding(ours, theirs, length, pads):
    assert len(ours) == length
    assert length <= len(theirs) <= length + 12, (length, len(theirs))
    assert not any(ours[p] for p in pads)             # our padding is zero
    np.testing.assert_array_equal(cdr_oracle.masked(ours, length, pads),
                                  cdr_oracle.masked(theirs, length, pads))


def joint_state(stamp_ns, names, pos, vel, eff, frame_id):
    msg = JointState()
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, NS)
    msg.header.frame_id = frame_id
    msg.name = list(names)
    msg.position, msg.velocity, msg.effort = (np.asarray(a, float).tolist()
                                              for a in (pos, vel, eff))
    return msg


@settings(max_examples=150)
@given(stamp, st.lists(name, max_size=12), values, values, values, frame)
@example(0, [], np.zeros(0), np.zeros(0), np.zeros(0), '')
@example(-1, [f'mode_{k}' for k in range(100)], np.arange(100.0), np.arange(100.0),
         np.array([np.nan, np.inf, -np.inf]), 'corrected')
def test_joint_state_byte_for_byte_and_both_ways(stamp_ns, names, pos, vel, eff, frame_id):
    msg = joint_state(stamp_ns, names, pos, vel, eff, frame_id)
    theirs = serialize_message(msg)
    ours = templates.JointStateTemplate(names, len(pos), len(vel), len(eff),
                                        frame_id).fill(stamp_ns, pos, vel, eff)
    assert ours == cdr.encode_joint_state(stamp_ns, names, pos, vel, eff, frame_id)
    same_bytes_but_padding(ours, theirs, *cdr_oracle.joint_state(frame_id, names, len(pos),
                                                                 len(vel), len(eff)))
    # their bytes decoded by ours: the expected names, others, and the bag decoder
    for decode in (templates.JointStateReader(names), templates.JointStateReader(names + ['x']),
                   codec.JointStateDecoder()):
        s = decode(theirs)
        assert (s.stamp_ns, s.frame_id, list(s.name)) == (stamp_ns, frame_id, list(names))
        for got, want in zip((s.position, s.velocity, s.effort), (pos, vel, eff)):
            same(got, want)
    # ours decoded by theirs
    back = deserialize_message(ours, JointState)
    assert (back.header.stamp.sec, back.header.stamp.nanosec) == divmod(stamp_ns, NS)
    assert back.header.frame_id == frame_id and list(back.name) == list(names)
    for got, want in zip((back.position, back.velocity, back.effort), (pos, vel, eff)):
        same(got, want)


def test_the_fast_path_holds_on_rclpy_bytes():
    """The padding garbage of rclpy does not send typed messages to the full decode."""
    names = [f'xi_{k}' for k in range(1, 41)]        # 'xi_1'..'xi_9' are padded: 5 bytes
    reader = templates.JointStateReader(names)
    for k in range(200):
        s = reader(serialize_message(joint_state(k, names, np.full(40, k), [], [], 'c')))
        assert s.stamp_ns == k and s.position[0] == k
    assert reader.slow == 0 and reader.fast + reader.masked == 200


@settings(max_examples=80)
@given(values)
@example(np.array([np.nan, np.inf, -np.inf, -0.0]))
def test_float64_multi_array_empty_layout(data):
    msg = Float64MultiArray(data=np.asarray(data, float).tolist())
    theirs = serialize_message(msg)
    ours = templates.Float64MultiArrayTemplate(len(data)).fill(data)
    same_bytes_but_padding(ours, theirs, *cdr_oracle.float64_multi_array((), len(data)))
    same(templates.decode_float64_multi_array(theirs), data)
    back = deserialize_message(ours, Float64MultiArray)
    assert back.layout.dim == [] and back.layout.data_offset == 0
    same(back.data, data)


@settings(max_examples=80)
@given(values, st.lists(st.tuples(name, st.integers(0, 2 ** 32 - 1), st.integers(0, 2 ** 32 - 1)),
                        min_size=1, max_size=4), st.integers(0, 2 ** 32 - 1))
def test_float64_multi_array_with_dims(data, dims, data_offset):
    msg = Float64MultiArray(data=np.asarray(data, float).tolist())
    msg.layout.dim = [MultiArrayDimension(label=label, size=size, stride=stride)
                      for label, size, stride in dims]
    msg.layout.data_offset = data_offset
    theirs = serialize_message(msg)
    ours = cdr.encode_float64_multi_array(data, dims, data_offset)
    same_bytes_but_padding(ours, theirs, *cdr_oracle.float64_multi_array(dims, len(data)))
    parsed = cdr.parse_float64_multi_array(theirs)
    assert parsed.dims == [tuple(d) for d in dims] and parsed.data_offset == data_offset
    same(templates.decode_float64_multi_array(theirs), data)
    back = deserialize_message(ours, Float64MultiArray)
    assert [(d.label, d.size, d.stride) for d in back.layout.dim] == [tuple(d) for d in dims]
    same(back.data, data)


@given(st.floats(allow_nan=True, allow_infinity=True, width=64))
@example(-0.0)
def test_float64(value):
    theirs = serialize_message(Float64(data=value))
    ours = templates.Float64Template().fill(value)
    same_bytes_but_padding(ours, theirs, *cdr_oracle.float64())
    same(templates.decode_float64(theirs), value)
    same(deserialize_message(ours, Float64).data, value)


@given(stamp)
@example(0)
@example(2 ** 31 * NS - 1)
def test_clock(stamp_ns):
    msg = Clock()
    msg.clock.sec, msg.clock.nanosec = divmod(stamp_ns, NS)
    theirs = serialize_message(msg)
    ours = templates.ClockTemplate().fill(stamp_ns)
    same_bytes_but_padding(ours, theirs, *cdr_oracle.clock())
    assert templates.decode_clock(theirs) == stamp_ns
    back = deserialize_message(ours, Clock).clock
    assert back.sec * NS + back.nanosec == stamp_ns
