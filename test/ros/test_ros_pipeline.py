"""The three nodes in one executor on real rclpy and Fast DDS (launch-free)."""

from beam_observer.core.plant import input_vector, InputSignal, ModalPlant
from beam_observer.ros.messages import joint_state, ns_to_stamp
from beam_observer.studies.analysis import paper_initial_error
from beam_observer.testing import parameters, Pipeline, spin_until
import numpy as np
import pytest
from rcl_interfaces.srv import SetParameters
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64

FAST = {'plant.real_time_factor': 50.0}


def _run_until(pipe, t_end, timeout):
    errors = pipe.record('error_norm_sq', Float64, transform=lambda m: m.data)
    ok = pipe.spin_until(lambda: pipe.monitor.last_stamp is not None
                         and pipe.monitor.last_stamp >= t_end * 1e9, timeout)
    assert ok, f'simulation reached only {pipe.plant.step_index} steps'
    return np.array(errors.messages)


def test_sampled_converges_below_1e_minus_20_in_20_s(ros_context):
    """
    Sim time, default beam, N = 16, gamma = 6, sampled, 1 kHz, sine on the body force.

    The matched case (``plant.modes = modes``): the plant is the observer's
    model, so the error falls to round-off (with the default 100-mode plant it
    stops at the spillover floor: `test_spillover_floor_matches_the_offline_study`).
    """
    with Pipeline(ros_context, {'modes': 16, 'plant.modes': 16, 'observer.method': 'sampled'},
                  plant=FAST) as pipe:
        whole = pipe.record('state_error_sq', Float64, transform=lambda m: m.data)
        e = _run_until(pipe, 20.0, timeout=180)
        mon = pipe.monitor
        assert mon.matches > 5000     # one estimate per observer tick (ticks may cover 2 samples)
        assert mon.last < 1e-20 * mon.first
        # matched: no modes beyond N, the whole error is ||e_N||^2 and falls to round-off too
        assert mon.last_state == mon.last and whole[-1] < 1e-20 * mon.first
        # what a subscriber of error_norm_sq sees (it may miss some under load)
        assert e.size > 1000 and e[-1] < 1e-20 * mon.first
        # the first match is after the first correction: just below ||e(0)||^2
        e0 = np.sum(paper_initial_error(pipe.observer.system) ** 2)
        assert 0.9 * e0 < pipe.monitor.first <= e0
        assert np.all(np.diff(e) <= 1e-12 * e[:-1])


def test_zoh_shows_its_floor(ros_context):
    """The same (matched) with zoh: ||e||^2 stalls far above round-off (the comparison is real)."""
    with Pipeline(ros_context, {'modes': 16, 'plant.modes': 16, 'observer.method': 'zoh'},
                  plant=FAST) as pipe:
        e = _run_until(pipe, 12.0, timeout=180)
        tail = e[-2000:] / e[0]
        assert tail.min() > 1e-8, tail.min()
        assert e[-1] > 0.3 * e[-4000]


def _publish_stream(pipe, samples, block_size, rng, publishers, window_ns):
    """Publish /clock, then samples shuffled in blocks, late, with observer ticks between."""
    clock, outputs, inputs = publishers
    obs = pipe.observer
    est = obs.estimator
    sent = 0
    for start in range(0, len(samples), block_size):
        block = samples[start:start + block_size]
        late = block[-1][0] + window_ns // 4    # oldest sample of a block: <= 17 ms late
        clock.publish(Clock(clock=ns_to_stamp(late)))
        assert pipe.spin_until(lambda: obs.get_clock().now().nanoseconds >= late, 5)
        order = rng.permutation(len(block)) if rng is not None else range(len(block))
        for j, i in enumerate(order):
            stamp, y, u = block[i]
            inputs.publish(joint_state(stamp, obs.input_names, effort=u))
            outputs.publish(joint_state(stamp, obs.output_names, y))
            sent += 1
            if j % 3 == 2:     # the observer ticks while the block is still arriving
                assert pipe.spin_until(lambda: est.pending + est.processed + sum(
                    obs.rejected.values()) >= sent, 5)
                tick = late + (j // 3 + 1) * 1_000_000
                clock.publish(Clock(clock=ns_to_stamp(tick)))
                assert pipe.spin_until(lambda: obs.get_clock().now().nanoseconds >= tick, 5)
                pipe.spin_until(lambda: False, 0.003)
        assert pipe.spin_until(lambda: est.pending + est.processed + sum(
            obs.rejected.values()) >= sent, 5)
    final = samples[-1][0] + 10 * window_ns
    for k in range(5):       # the timer fires on clock messages: give it a few
        clock.publish(Clock(clock=ns_to_stamp(final + k * 1_000_000)))
        pipe.spin_until(lambda: est.processed >= sent, 0.2)
    assert pipe.spin_until(lambda: est.processed >= sent, 5)


def _stream_through_observer(context, samples, shuffle, namespace, window=0.02):
    overrides = {'modes': 8, 'qos.samples': 'reliable', 'qos.depth': 1000,
                 'observer.reorder_window': window}
    with Pipeline(context, overrides, nodes=('observer',), namespace=namespace) as pipe:
        reliable = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        pubs = (pipe.probe.create_publisher(Clock, '/clock', 10),
                pipe.probe.create_publisher(JointState, 'outputs', reliable),
                pipe.probe.create_publisher(JointState, 'inputs', reliable))
        assert pipe.spin_until(lambda: pubs[1].get_subscription_count() > 0, 5)
        rng = np.random.default_rng(7) if shuffle else None
        est = pipe.observer.estimator
        if window == 0:      # the control: without a window, late samples are dropped
            with pytest.raises(AssertionError):
                _publish_stream(pipe, samples, 10, rng, pubs, 20_000_000)
            return pipe.observer.rejected
        _publish_stream(pipe, samples, 10, rng, pubs, 20_000_000)
        assert est.processed == len(samples), pipe.observer.rejected
        return est.observer.state, est.time_ns


def test_stamp_order_not_arrival_order(ros_context):
    """Samples shuffled in blocks, up to 17 ms late (window 20 ms), give the in-order estimate."""
    from beam_observer.core.beam import BeamParameters
    from beam_observer.core.modal import build_system
    system = build_system(BeamParameters(), 8)
    plant = ModalPlant(system, 1e-3, paper_initial_error(system))
    sine = [InputSignal('sine', 0, 1.0, 3.0)]
    samples = []
    for k in range(400):
        u = input_vector(sine, system.n_inputs, plant.time)
        samples.append((1_000_000_000 + k * 1_000_000, plant.output(), u))
        plant.step(u)
    in_order, t1 = _stream_through_observer(ros_context, samples, False, 'inorder')
    shuffled, t2 = _stream_through_observer(ros_context, samples, True, 'shuffled')
    assert t1 == t2 == samples[-1][0]
    np.testing.assert_array_equal(shuffled, in_order)
    # and it is the right estimate: the error to the true state has fallen
    truth = ModalPlant(system, 1e-3, paper_initial_error(system))
    for k in range(399):
        truth.step(samples[k][2])
    e = np.sum((truth.state - in_order) ** 2) / np.sum(paper_initial_error(system) ** 2)
    assert e < 0.5
    # control: with no reorder window the same delivery loses samples as 'old'
    rejected = _stream_through_observer(ros_context, samples, True, 'nowindow', window=0.0)
    assert rejected.get(('outputs', 'old'), 0) > 50


def _set(pipe, name, value):
    node_name = pipe.observer.get_fully_qualified_name()
    client = pipe.probe.create_client(SetParameters, f'{node_name}/set_parameters')
    assert spin_until(pipe.executor, client.service_is_ready, 10)
    req = SetParameters.Request(parameters=[p.to_parameter_msg()
                                            for p in parameters({name: value})])
    future = client.call_async(req)
    assert spin_until(pipe.executor, future.done, 10)
    pipe.probe.destroy_client(client)
    return future.result().results[0]


def test_runtime_gain_change_and_refusals(ros_context):
    """SetParameters: a valid change takes effect; invalid ones are refused, old gains stay."""
    with Pipeline(ros_context, {'modes': 6}, nodes=('observer',), namespace='gains') as pipe:
        obs = pipe.observer
        res = _set(pipe, 'observer.gains', [1.0, 2.0, 3.0, 4.0, 5.0])
        assert res.successful, res.reason
        np.testing.assert_array_equal(obs.estimator.observer.gamma, [1, 2, 3, 4, 5])
        k_before = obs.estimator.observer._k.copy()
        for bad, words in (([1.0, -2.0, 3.0, 4.0, 5.0], 'observer.gains'),
                           ([1.0, 2.0], '5 values'),
                           ([1.0, 2.0, float('nan'), 4.0, 5.0], 'observer.gains')):
            res = _set(pipe, 'observer.gains', bad)
            assert not res.successful and words in res.reason, res.reason
        np.testing.assert_array_equal(obs.estimator.observer.gamma, [1, 2, 3, 4, 5])
        np.testing.assert_array_equal(obs.estimator.observer._k, k_before)
        assert list(obs.get_parameter('observer.gains').value) == [1, 2, 3, 4, 5]
        res = _set(pipe, 'beam.length', 2.0)
        assert not res.successful and 'read-only' in res.reason
        res = _set(pipe, 'observer.method', 'euler')
        assert not res.successful and 'sampled' in res.reason
        res = _set(pipe, 'observer.method', 'zoh')
        assert res.successful and obs.estimator.observer.method == 'zoh'
        np.testing.assert_array_equal(obs.estimator.observer.gamma, [1, 2, 3, 4, 5])


def test_kalman_method_in_the_node_converges_under_noise(ros_context):
    """Run observer.method: kalman in observer_node on noisy outputs: the error falls."""
    overrides = {'modes': 6, 'plant.modes': 6, 'observer.method': 'kalman',
                 'plant.noise.sigma': [1e-3],
                 'observer.kalman.measurement_sigma': [1e-3]}
    with Pipeline(ros_context, overrides, namespace='kalman', plant=FAST) as pipe:
        e = _run_until(pipe, 4.0, timeout=120)
        assert pipe.observer.estimator.observer.method == 'kalman'
        mon = pipe.monitor
        tail = e[-500:]
        assert np.all(np.isfinite(tail))
        assert np.median(tail) < 1e-2 * mon.first
