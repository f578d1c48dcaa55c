"""
The one CDR codec of the hot messages (recorded/cdr.py, templates.py) against rosbags, without ROS.

rosbags' serialiser is the independent reference here (it writes padding
as zeros, so the bytes compare whole); test/ros/test_templates_rclpy.py
checks the same against rclpy's own serialiser.  Names of every length
modulo 8, empty and long arrays, frame_ids of every length modulo 4,
non-finite values; big-endian, other encapsulations and every truncation
refused with the reason.
"""

from beam_observer.core.estimator import STATUSES
from beam_observer.recorded import cdr, codec, templates
from beam_observer.recorded.cdr import MalformedMessage, NS
import cdr_oracle
from hypothesis import example, given, settings, strategies as st
from hypothesis.extra.numpy import arrays
import numpy as np
import pytest

JS, F64, F64MA, CLOCK = ('sensor_msgs/msg/JointState', 'std_msgs/msg/Float64',
                         'std_msgs/msg/Float64MultiArray', 'rosgraph_msgs/msg/Clock')
TS = codec.typestore()
T = TS.types

# names whose UTF-8 length takes every value mod 8 (with a multi-byte character or two)
name = st.text(st.sampled_from('ab_9\u00e9\u4e2d'), max_size=17)
frame = st.text(st.sampled_from('xy: \u00e9'), max_size=13)
values = arrays(np.float64, st.integers(0, 70),
                elements=st.floats(allow_nan=True, allow_infinity=True, width=64))
stamp = st.integers(-2 ** 31 * NS, 2 ** 31 * NS - 1)


def ros_time(stamp_ns):
    sec, nsec = divmod(stamp_ns, NS)
    return T['builtin_interfaces/msg/Time'](sec=sec, nanosec=nsec)


def rosbags_joint_state(stamp_ns, names, pos, vel, eff, frame_id):
    msg = T[JS](header=T['std_msgs/msg/Header'](stamp=ros_time(stamp_ns), frame_id=frame_id),
                name=list(names), position=np.asarray(pos, float),
                velocity=np.asarray(vel, float), effort=np.asarray(eff, float))
    return msg, bytes(TS.serialize_cdr(msg, JS))


def rosbags_multi_array(data, dims=(), data_offset=0):
    dim = T['std_msgs/msg/MultiArrayDimension']
    layout = T['std_msgs/msg/MultiArrayLayout'](
        dim=[dim(label=label, size=size, stride=stride) for label, size, stride in dims],
        data_offset=data_offset)
    msg = T[F64MA](layout=layout, data=np.asarray(data, float))
    return bytes(TS.serialize_cdr(msg, F64MA))


def same(a, b):
    """Equal arrays, NaN equal to NaN (the bytes are compared elsewhere)."""
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def check_sample(s, stamp_ns, frame_id, names, pos, vel, eff):
    assert (s.stamp_ns, s.frame_id, list(s.name)) == (stamp_ns, frame_id, list(names))
    for got, want in zip((s.position, s.velocity, s.effort), (pos, vel, eff)):
        assert got.dtype == np.float64
        same(got, want)


def refused(call, buf, *words):
    with pytest.raises(MalformedMessage) as err:
        call(buf)
    assert err.value.reason == 'malformed'
    for word in words:
        assert word in err.value.detail, err.value.detail
    return err.value.detail


@settings(max_examples=150)
@given(stamp, st.lists(name, max_size=12), values, values, values, frame)
@example(0, [], np.zeros(0), np.zeros(0), np.zeros(0), '')
@example(1, [f'q{k}' for k in range(100)], np.arange(100.0), np.zeros(0),
         np.full(100, np.nan), 'c')
def test_joint_state_matches_rosbags_both_ways(stamp_ns, names, pos, vel, eff, frame_id):
    msg, ref = rosbags_joint_state(stamp_ns, names, pos, vel, eff, frame_id)
    length, pads = cdr_oracle.joint_state(frame_id, names, len(pos), len(vel), len(eff))
    assert len(ref) == length and not any(ref[p] for p in pads)
    # encode: the one-off encoder and the template give rosbags' bytes exactly
    assert cdr.encode_joint_state(stamp_ns, names, pos, vel, eff, frame_id) == ref
    template = templates.JointStateTemplate(names, len(pos), len(vel), len(eff), frame_id)
    assert template.fill(stamp_ns, pos, vel, eff) == ref
    back = TS.deserialize_cdr(ref, JS)
    assert list(back.name) == list(names) and back.header.frame_id == frame_id
    # decode: the reader (fast path, then a fresh one on the full decode) and the bag decoder
    reader = templates.JointStateReader(names)
    for decode in (reader, templates.JointStateReader(['other']), codec.JointStateDecoder(),
                   templates.JointStateReader(names, copy=True)):
        check_sample(decode(ref), stamp_ns, frame_id, names, pos, vel, eff)
    assert (reader.fast, reader.slow) == (1, 0)


@settings(max_examples=60)
@given(st.lists(name, min_size=1, max_size=8), values, frame, st.randoms(use_true_random=False))
def test_padding_garbage_still_takes_the_fast_path(names, pos, frame_id, rnd):
    """Padding left uninitialised (as rclpy leaves it) still takes the masked fast path."""
    ref = cdr.encode_joint_state(7, names, pos, (), pos, frame_id)
    length, pads = cdr_oracle.joint_state(frame_id, names, len(pos), 0, len(pos))
    dirty = bytearray(ref)
    for p in pads:
        dirty[p] = rnd.randrange(1, 256)
    reader = templates.JointStateReader(names)
    check_sample(reader(bytes(dirty)), 7, frame_id, names, pos, [], pos)
    # the block holds padding when a name but the last is not 3 mod 4 bytes long
    padded_block = any((len(n.encode()) + 1) % 4 for n in names[:-1])
    assert (reader.fast, reader.masked, reader.slow) == ((0, 1, 0) if padded_block else (1, 0, 0))
    # a differing data byte of the block (the first name's first byte) is never masked away
    if names[0]:
        w = cdr_oracle.Walk()
        w.primitive(4, 2)
        w.string(frame_id)
        w.primitive(4, 2)             # the count, the first name's length
        other = bytearray(dirty)
        other[w.end] ^= 0x01
        s = reader(bytes(other))
        assert reader.slow == 1 and s.name[0] != names[0]


@settings(max_examples=100)
@given(values)
@example(np.array([np.nan, np.inf, -np.inf, -0.0, 5e-324]))
def test_float64_multi_array_empty_layout_matches_rosbags(data):
    ref = rosbags_multi_array(data)
    length, pads = cdr_oracle.float64_multi_array((), len(data))
    assert len(ref) == length
    assert cdr.encode_float64_multi_array(data) == ref
    template = templates.Float64MultiArrayTemplate(len(data))
    assert template.fill(data) == ref
    same(templates.decode_float64_multi_array(ref), data)
    same(TS.deserialize_cdr(template.fill(data), F64MA).data, data)


@settings(max_examples=100)
@given(values, st.lists(st.tuples(name, st.integers(0, 2 ** 32 - 1), st.integers(0, 2 ** 32 - 1)),
                        max_size=4), st.integers(0, 2 ** 32 - 1))
def test_float64_multi_array_with_dims_decodes(data, dims, data_offset):
    ref = rosbags_multi_array(data, dims, data_offset)
    assert cdr.encode_float64_multi_array(data, dims, data_offset) == ref
    parsed = cdr.parse_float64_multi_array(ref)
    assert parsed.dims == [tuple(d) for d in dims] and parsed.data_offset == data_offset
    same(templates.decode_float64_multi_array(ref), data)


@given(st.floats(allow_nan=True, allow_infinity=True, width=64))
@example(float('nan'))
@example(-0.0)
def test_float64_matches_rosbags(value):
    """12 bytes, the value at byte 4 (the encoder wrote 16, with 4 zero bytes before it)."""
    ref = bytes(TS.serialize_cdr(T[F64](data=value), F64))
    assert len(ref) == cdr_oracle.float64()[0] == 12
    assert codec.encode_float64(value) == templates.Float64Template().fill(value) == ref
    same(templates.decode_float64(ref), value)


@given(stamp)
@example(0)
@example(-1)
def test_clock_matches_rosbags(stamp_ns):
    ref = bytes(TS.serialize_cdr(T[CLOCK](clock=ros_time(stamp_ns)), CLOCK))
    assert len(ref) == cdr_oracle.clock()[0]
    assert templates.ClockTemplate().fill(stamp_ns) == cdr.encode_clock(stamp_ns) == ref
    assert templates.decode_clock(ref) == stamp_ns


def test_big_endian_and_other_encapsulations_are_refused_with_the_reason():
    msg, _ = rosbags_joint_state(5, ['a', 'bb'], [1.0, 2.0], [], [3.0], 'corrected')
    big = bytes(TS.serialize_cdr(msg, JS, little_endian=False))
    assert big[:2] == b'\x00\x00'
    reader = templates.JointStateReader(['a', 'bb'])
    refused(reader, big, 'big-endian CDR', 'only little-endian')
    # the bag decoder reads it through rosbags instead
    check_sample(codec.JointStateDecoder()(big), 5, 'corrected', ['a', 'bb'], [1, 2], [], [3])
    refused(reader, b'\x00\x03' + big[2:], 'encapsulation 0x0003')
    f64 = bytes(TS.serialize_cdr(T[F64](data=1.5), F64, little_endian=False))
    refused(templates.decode_float64, f64, 'big-endian')
    clock = bytes(TS.serialize_cdr(T[CLOCK](clock=ros_time(3)), CLOCK, little_endian=False))
    refused(templates.decode_clock, clock, 'big-endian')
    multi = bytes(TS.serialize_cdr(T[F64MA](layout=T['std_msgs/msg/MultiArrayLayout'](
        dim=[], data_offset=0), data=np.ones(3)), F64MA, little_endian=False))
    refused(templates.decode_float64_multi_array, multi, 'big-endian')


@pytest.mark.parametrize('names, arrays, frame_id', [
    (['a', 'bb', 'ccc', 'dddd', 'eeeee'], ([1.0, 2.0], [3.0], []), 'predicted'),
    ([], ([], [], []), ''),
    (['x'], ([], [], [1.0, 2.0, 3.0]), 'zero: late'),
])
def test_every_truncation_of_a_joint_state_is_refused(names, arrays, frame_id):
    raw = cdr.encode_joint_state(9, names, *arrays, frame_id=frame_id)
    decoders = (templates.JointStateReader(names), templates.JointStateReader(),
                codec.JointStateDecoder())
    for decode in decoders:
        decode(raw)                           # learn the layout: the fast path is tried below
    for cut in range(len(raw)):
        for decode in decoders:
            detail = refused(decode, raw[:cut])
            assert 'truncated' in detail or 'past the end' in detail or 'shorter' in detail, \
                detail


def test_every_truncation_of_the_other_types_is_refused():
    for decode, raw in ((templates.decode_float64, cdr.encode_float64(1.0)),
                        (templates.decode_clock, cdr.encode_clock(5)),
                        (templates.decode_float64_multi_array,
                         cdr.encode_float64_multi_array([1.0, 2.0], [('rows', 2, 2)])),
                        (templates.decode_float64_multi_array,
                         cdr.encode_float64_multi_array([]))):
        for cut in range(len(raw)):
            refused(decode, raw[:cut])


def test_lengths_that_run_past_the_end_are_named():
    raw = bytearray(cdr.encode_joint_state(0, ['a'], [1.0], frame_id='f'))
    raw[12:16] = (1000).to_bytes(4, 'little')              # frame_id length
    refused(templates.JointStateReader(['a']), bytes(raw), 'frame_id runs past the end')
    raw = bytearray(cdr.encode_joint_state(0, ['a'], [1.0]))
    raw[20:24] = (2 ** 31).to_bytes(4, 'little')           # names count
    refused(templates.JointStateReader(['a']), bytes(raw), 'names run past the end')
    raw = bytearray(cdr.encode_joint_state(0, ['a'], [1.0]))
    at = len(raw) - 8 - 4 - 4 - 4                          # the position count
    assert raw[at:at + 4] == (1).to_bytes(4, 'little')
    raw[at:at + 4] = (5).to_bytes(4, 'little')
    for reader in (templates.JointStateReader(['a']), templates.JointStateReader(['b'])):
        refused(reader, bytes(raw), 'an array of 5 values runs past the end')
    refused(templates.decode_clock, cdr.HEADER + (1).to_bytes(4, 'little')
            + (NS).to_bytes(4, 'little'), 'nanosec')


def test_other_names_take_the_full_decode_and_say_which():
    reader = templates.JointStateReader(['a', 'b'])
    s = reader(cdr.encode_joint_state(0, ['b', 'a'], [1.0, 2.0]))      # same bytes, other order
    assert s.name == ['b', 'a'] and (reader.fast, reader.slow) == (0, 1)
    s = reader(cdr.encode_joint_state(0, ['a', 'b', 'c'], [1.0, 2.0, 3.0]))
    assert s.name == ['a', 'b', 'c'] and reader.slow == 2
    s = reader(cdr.encode_joint_state(0, ['a', 'b'], [1.0, 2.0]))
    assert reader.fast == 1 and s.name is reader.names
    # the bag decoder learns the names of the last full decode
    learn = codec.JointStateDecoder()
    for names in (['a'], ['a'], ['b'], ['b'], ['a']):
        assert learn(cdr.encode_joint_state(0, names, [1.0])).name == names
    assert (learn.fast, learn.slow) == (2, 3)


def test_templates_write_in_place_through_aligned_views():
    t = templates.JointStateTemplate(['m1', 'm2', 'm3'], 3, 3, 0, frame_id='corrected')
    assert t.position.flags.aligned and t.velocity.flags.aligned and t.position.flags.writeable
    first = t.fill(NS + 1, [1.0, 2.0, 3.0], [4.0, 5.0, 6.0])
    t.position[:] = [7.0, 8.0, 9.0]           # written directly, published by fill(stamp)
    second = t.fill(2 * NS)
    s = templates.JointStateReader(['m1', 'm2', 'm3'])(second)
    assert s.stamp_ns == 2 * NS and list(s.position) == [7, 8, 9] and list(s.velocity) == [4, 5, 6]
    assert templates.JointStateReader()(first).stamp_ns == NS + 1        # bytes, not a view
    for short in ([1.0, 2.0], [1.0], np.ones(4)):          # one value would broadcast
        with pytest.raises(ValueError, match='position: '):
            t.fill(0, short)
    for bad in (2 ** 31 * NS, -2 ** 31 * NS - 1):
        with pytest.raises(ValueError, match='builtin_interfaces/Time'):
            t.fill(bad)
    with pytest.raises(ValueError):
        templates.JointStateTemplate(['a'], -1)
    m = templates.Float64MultiArrayTemplate(4)
    assert m.data.flags.aligned
    with pytest.raises(ValueError):
        m.fill([1.0])
    assert templates.Float64Template().value.flags.aligned


def test_one_template_per_status():
    names = ['xi_1', 'xi_2']
    ts = templates.TemplateSet(names, 2, 2, frame_ids=STATUSES)
    for status in STATUSES:
        raw = ts.fill(status, 3, [1.0, 2.0], [3.0, 4.0])
        _, ref = rosbags_joint_state(3, names, [1, 2], [3, 4], [], status)
        assert raw == ref
        assert templates.JointStateReader(names)(raw).frame_id == status
    assert len({id(ts[s].buffer) for s in STATUSES}) == len(STATUSES)
    with pytest.raises(KeyError, match='not one of'):
        ts['made up']
    stamped = templates.TemplateSet(['body_force', 'piezo_1'], n_effort=2,
                                    frame_ids=('command', 'zero: disabled', 'zero: stale',
                                               'zero: late'))
    s = codec.decode_joint_state(stamped.fill('zero: late', 4, effort=[0.0, 0.0]))
    assert s.frame_id == 'zero: late' and list(s.effort) == [0, 0]


def test_a_command_with_a_million_dims_is_refused_at_once():
    """16 MB of empty ``layout.dim`` entries cost the plant's callback 2.2 s of parsing."""
    import time
    many = cdr.encode_float64_multi_array([1.0, 0.0, 0.0], dims=[('', 0, 0)] * 1_000_000)
    t = time.perf_counter()
    with pytest.raises(cdr.MalformedMessage, match='1000000 dims'):
        templates.decode_float64_multi_array(many)
    assert time.perf_counter() - t < 0.05
    few = cdr.encode_float64_multi_array([1.0, 0.0, 0.0], dims=[('x', 3, 3)] * cdr.MAX_DIMS)
    same(templates.decode_float64_multi_array(few), [1.0, 0.0, 0.0])
