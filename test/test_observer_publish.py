"""``observer.publish: timer | sample`` through the node (issue 13), on real rclpy and Fast DDS."""

import time

from beam_observer.messages import joint_state, ns_to_stamp, stamp_to_ns
from beam_observer.model.analysis import paper_initial_error
from beam_observer.model.beam import BeamParameters
from beam_observer.model.modal import build_system
from beam_observer.model.plant import input_vector, InputSignal, ModalPlant
from beam_observer.testing import Pipeline
import numpy as np
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

START_NS = 1_000_000_000
DT_NS = 1_000_000


def _samples(n):
    system = build_system(BeamParameters(), 8)
    plant = ModalPlant(system, DT_NS * 1e-9, paper_initial_error(system))
    sine = [InputSignal('sine', 0, 1.0, 3.0)]
    out = []
    for k in range(n):
        u = input_vector(sine, system.n_inputs, plant.time)
        out.append((START_NS + k * DT_NS, plant.output(), u))
        plant.step(u)
    return out


def _stream(context, samples, publish, namespace):
    """Publish the samples in order on sim time, one per clock millisecond; return estimates."""
    overrides = {'modes': 8, 'qos.samples': 'reliable', 'qos.depth': 1000,
                 'observer.publish': publish}
    with Pipeline(context, overrides, nodes=('observer',), namespace=namespace) as pipe:
        reliable = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        clock = pipe.probe.create_publisher(Clock, '/clock', 10)
        outputs = pipe.probe.create_publisher(JointState, 'outputs', reliable)
        inputs = pipe.probe.create_publisher(JointState, 'inputs', reliable)
        estimates = pipe.record('estimate', JointState, qos=reliable, transform=lambda m: (
            stamp_to_ns(m.header.stamp), m.header.frame_id, np.array(m.position),
            np.array(m.velocity)))
        obs = pipe.observer
        est = obs.estimator
        assert pipe.spin_until(lambda: outputs.get_subscription_count() > 0
                               and len(pipe.probe.get_subscriptions_info_by_topic(
                                   f'/{namespace}/estimate')) > 0, 5)
        for k, (stamp, y, u) in enumerate(samples):
            clock.publish(Clock(clock=ns_to_stamp(stamp)))
            assert pipe.spin_until(lambda: obs.get_clock().now().nanoseconds >= stamp, 5)
            inputs.publish(joint_state(stamp, obs.input_names, effort=u))
            outputs.publish(joint_state(stamp, obs.output_names, y))
            assert pipe.spin_until(lambda: est.latest_input_ns == stamp and est.queue_lengths[
                'outputs'] + est.processed >= k + 1, 5)
        final = samples[-1][0] + 10 * DT_NS
        for j in range(10):          # the timer fires on clock messages: give it a few
            clock.publish(Clock(clock=ns_to_stamp(final + j * DT_NS)))
            pipe.spin_until(lambda: est.processed >= len(samples), 0.1)
        assert est.processed == len(samples), obs.rejected
        pipe.spin_until(lambda: False, 0.3)
        return {s: (xi, eta) for s, status, xi, eta in estimates.messages
                if status == 'corrected'}


def test_publish_sample_gives_the_timer_estimates_through_the_node(ros_context):
    """The same stream through a timer node and a sample node: equal estimates by stamp."""
    samples = _samples(150)
    timer = _stream(ros_context, samples, 'timer', 'pubtimer')
    sample = _stream(ros_context, samples, 'sample', 'pubsample')
    common = sorted(set(timer) & set(sample))
    print(f'timer published {len(timer)} corrected estimates, sample {len(sample)}, '
          f'{len(common)} at common stamps')
    assert len(sample) == len(samples)            # one per sample, on arrival
    assert len(common) > 100
    worst = max(np.max(np.abs(timer[s][0] - sample[s][0])) for s in common)
    assert worst <= 1e-12 * max(np.max(np.abs(timer[s][0])) for s in common), worst


def _latency(context, publish, seconds, rate=200.0):
    """Publish samples stamped at their publish time from a probe; ms until their estimate."""
    overrides = {'modes': 8, 'observer.publish': publish}
    samples = _samples(int(seconds * rate) + 10)
    with Pipeline(context, overrides, sim_time=False, nodes=('observer',),
                  namespace=f'lat{publish}') as pipe:
        obs = pipe.observer
        outputs = pipe.probe.create_publisher(JointState, 'outputs', 10)
        inputs = pipe.probe.create_publisher(JointState, 'inputs', 10)
        lags = pipe.record('estimate', JointState, transform=lambda m: (
            time.time_ns() - stamp_to_ns(m.header.stamp)) if m.header.frame_id == 'corrected'
            else None)
        assert pipe.spin_until(lambda: outputs.get_subscription_count() > 0, 5)
        k = iter(range(len(samples)))

        def send():
            _, y, u = samples[next(k)]
            stamp = time.time_ns()
            inputs.publish(joint_state(stamp, obs.input_names, effort=u))
            outputs.publish(joint_state(stamp, obs.output_names, y))

        timer = pipe.probe.create_timer(1.0 / rate, send)
        pipe.spin_until(lambda: False, seconds)
        pipe.probe.destroy_timer(timer)
        got = np.array([x for x in lags.messages if x is not None]) / 1e6
        print(publish, 'processed', obs.estimator.processed, 'rejected', obs.rejected,
              'input gaps', obs.estimator.input_gaps)
    return got


def test_publish_sample_has_lower_latency(ros_context):
    """p50 and p99 from a sample's publish to its estimate's arrival, both modes."""
    timer = _latency(ros_context, 'timer', 3.0)
    sample = _latency(ros_context, 'sample', 3.0)
    t50, t99 = np.percentile(timer, [50, 99])
    s50, s99 = np.percentile(sample, [50, 99])
    print(f'latency publish -> estimate, N = 8, samples at 200 Hz, observer.rate 1 kHz, '
          f'reorder_window 2 ms, 3 s each: timer p50 {t50:.3f} ms p99 {t99:.3f} ms '
          f'({timer.size} estimates); sample p50 {s50:.3f} ms p99 {s99:.3f} ms ({sample.size})')
    assert timer.size > 300 and sample.size > 300
    assert s50 < t50
