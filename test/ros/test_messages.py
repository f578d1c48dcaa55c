"""Hot-path helpers: validation, reused JointStates and marker points, one-shot flow steps."""

from beam_observer.core.beam import BeamParameters
from beam_observer.core.modal import build_system
from beam_observer.ros.markers import DeflectionMarker
from beam_observer.ros.messages import JointStateWriter, MAX_ABS, read_vector, SampleError
import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import JointState
from visualization_msgs.msg import Marker

NAMES = ['a', 'b', 'c', 'd', 'e']


def _msg(values, names=NAMES):
    msg = JointState()
    msg.name = list(names)
    msg.position = [float(v) for v in values]
    return msg


def test_read_vector_accepts_values_up_to_the_limit():
    # the sum of squares (5e24) is above MAX_ABS^2: the exact check must accept them
    values = read_vector(_msg([MAX_ABS] * 5), 'position', NAMES)
    assert values.tolist() == [MAX_ABS] * 5
    assert read_vector(_msg([-1.0, 2.0, 0.0, 1e-300, 3.5]), 'position', NAMES)[1] == 2.0


@pytest.mark.parametrize('values, reason', [
    ([0.0, np.nan, 0.0, 0.0, 0.0], 'non_finite'),
    ([0.0, 0.0, 0.0, 0.0, -np.inf], 'non_finite'),
    ([1e300, 0.0, 0.0, 0.0, 0.0], 'out_of_range'),
    ([0.0, 0.0, 0.0, 0.0, -1.0000001e12], 'out_of_range'),
    ([1e200, 1e200, 0.0, 0.0, 0.0], 'out_of_range'),    # the sum of squares overflows
])
def test_read_vector_rejects(values, reason):
    with pytest.raises(SampleError) as err:
        read_vector(_msg(values), 'position', NAMES)
    assert err.value.reason == reason


def test_read_vector_names_as_tuple_and_wrong_names():
    msg = _msg(range(5))
    msg.name = tuple(NAMES)
    assert read_vector(msg, 'position', NAMES).shape == (5,)
    with pytest.raises(SampleError) as err:
        read_vector(_msg(range(5), NAMES[::-1]), 'position', NAMES)
    assert err.value.reason == 'wrong_names'


def test_writer_reuses_one_message_and_serialises_each_fill():
    writer = JointStateWriter(['m1', 'm2', 'm3'], ('position', 'velocity'))
    w = np.array([1 + 2j, 3 + 4j, 5 + 6j])
    first = serialize_message(writer.fill(1_500_000_001, w.real, w.imag, frame_id='corrected'))
    w[:] = [7 + 8j, 9 + 1j, 2 + 3j]
    msg = writer.fill(2_000_000_000, w.real, w.imag, frame_id='held')
    assert msg is writer.msg
    a, b = (deserialize_message(s, JointState) for s in (first, serialize_message(msg)))
    assert (a.header.stamp.sec, a.header.stamp.nanosec, a.header.frame_id) == (
        1, 500_000_001, 'corrected')
    assert list(a.position) == [1, 3, 5] and list(a.velocity) == [2, 4, 6]
    assert (b.header.stamp.sec, b.header.frame_id) == (2, 'held')
    assert list(b.position) == [7, 9, 2] and list(b.velocity) == [8, 1, 3]
    assert list(b.name) == ['m1', 'm2', 'm3'] and list(b.effort) == []
    with pytest.raises(ValueError):
        writer.fill(0, np.zeros(4), np.zeros(3))


def test_marker_points_follow_the_state():
    system = build_system(BeamParameters(), 4)
    marker = DeflectionMarker(system, 16, 'estimate', (1.0, 0.0, 0.0, 1.0))
    for xi in (np.array([1.0, 0.0, 0.0, 0.0]), np.array([0.0, -2.0, 0.5, 0.0])):
        filled = marker.fill(marker.msg.header.stamp, xi)
        msg = deserialize_message(serialize_message(filled), Marker)
        assert len(msg.points) == 16
        np.testing.assert_allclose([p.z for p in msg.points], marker.deflection(xi))
        np.testing.assert_allclose([p.x for p in msg.points], marker.x)


def test_advance_once_is_the_modal_flow():
    from beam_observer.core.flow import advance_once, ModalFlow
    system = build_system(BeamParameters(), 40)
    rng = np.random.default_rng(1)
    for tau in (1e-3, 1.0007e-3, 3.3e-4, 0.25, 0.0):
        w = rng.standard_normal(40) + 1j * rng.standard_normal(40)
        u = rng.standard_normal(system.n_inputs)
        for inp in (None, u):
            a, b = w.copy(), w.copy()
            ModalFlow(system.omega, system.b1, tau).advance(a, inp)
            advance_once(b, system.omega, system.b1, tau, inp)
            np.testing.assert_allclose(b, a, rtol=1e-13, atol=1e-15 * np.abs(a).max())


def test_observer_propagates_jittered_steps_as_cached_ones():
    from beam_observer.core.flow import ModalFlow
    from beam_observer.core.observer import Observer
    system = build_system(BeamParameters(), 16)
    u = np.array([1.0, -0.5, 0.25])
    obs = Observer(system, [6.0] * 5, 1e-3)
    obs.reset(np.linspace(-1, 1, 32))
    xi, eta = obs.xi.copy(), obs.eta.copy()
    for tau in (1.1e-3, 0.9e-3, 1.1e-3, 1.1e-3, 2e-3):      # new, new, again (cached), ...
        obs.propagate(tau, u)
        ModalFlow(system.omega, system.b1, tau).apply(xi, eta, u)
    np.testing.assert_allclose(obs.state, np.concatenate([xi, eta]), rtol=1e-12, atol=1e-14)
