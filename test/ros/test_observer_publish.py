"""``observer.publish: timer | sample`` through the node (issue 13), on real rclpy and Fast DDS."""

import time

from beam_observer.core.beam import BeamParameters
from beam_observer.core.modal import build_system
from beam_observer.core.plant import input_vector, InputSignal, ModalPlant
from beam_observer.ros.messages import joint_state, ns_to_stamp, stamp_to_ns
from beam_observer.studies.analysis import paper_initial_error
from beam_observer.testing import Pipeline
import numpy as np
import pytest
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


def _feed(pipe):
    """Return a reliable QoS and the probe's ``/clock``, ``outputs`` and ``inputs`` publishers."""
    reliable = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
    return (reliable, pipe.probe.create_publisher(Clock, '/clock', 10),
            pipe.probe.create_publisher(JointState, 'outputs', reliable),
            pipe.probe.create_publisher(JointState, 'inputs', reliable))


def _stream(context, samples, publish, namespace):
    """Publish the samples in order on sim time, one per clock millisecond; return estimates."""
    overrides = {'modes': 8, 'qos.samples': 'reliable', 'qos.depth': 1000,
                 'observer.publish': publish}
    with Pipeline(context, overrides, nodes=('observer',), namespace=namespace) as pipe:
        reliable, clock, outputs, inputs = _feed(pipe)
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
    # the timer node publishes one estimate per tick, so a loaded machine that folds
    # two samples into one tick leaves fewer common stamps (99 of 150 seen under load)
    assert len(common) >= 50
    worst = max(np.max(np.abs(timer[s][0] - sample[s][0])) for s in common)
    assert worst <= 1e-12 * max(np.max(np.abs(timer[s][0])) for s in common), worst


def _latency(context, seconds, rate=200.0):
    """
    Publish samples stamped at their publish time to a timer and a sample node side by side.

    Both observer nodes spin in one executor under the same load and get the
    same samples (the publishing order alternates); returns, per mode, the
    ms from each sample's publish to the arrival of its estimate.
    """
    from beam_observer.ros.observer_node import ObserverNode
    from beam_observer.testing import parameters
    samples = _samples(int(seconds * rate) + 10)
    with Pipeline(context, {'modes': 8, 'observer.publish': 'timer'}, sim_time=False,
                  nodes=('observer',), namespace='lattimer') as pipe:
        second = ObserverNode(context=context, namespace='latsample',
                              parameter_overrides=parameters(
                                  {'modes': 8, 'observer.publish': 'sample',
                                   'use_sim_time': False}))
        pipe.executor.add_node(second)
        try:
            nodes = {'timer': pipe.observer, 'sample': second}
            pubs, lags = {}, {}
            for mode, ns in (('timer', 'lattimer'), ('sample', 'latsample')):
                pubs[mode] = (pipe.probe.create_publisher(JointState, f'/{ns}/inputs', 10),
                              pipe.probe.create_publisher(JointState, f'/{ns}/outputs', 10))
                lags[mode] = pipe.record(f'/{ns}/estimate', JointState, transform=lambda m: (
                    time.time_ns() - stamp_to_ns(m.header.stamp))
                    if m.header.frame_id == 'corrected' else None)
            assert pipe.spin_until(lambda: all(p[1].get_subscription_count() > 0
                                               for p in pubs.values()), 5)
            obs = pipe.observer
            k = iter(range(len(samples)))

            def send():
                i = next(k)
                _, y, u = samples[i]
                for mode in (('timer', 'sample') if i % 2 else ('sample', 'timer')):
                    stamp = time.time_ns()
                    pubs[mode][0].publish(joint_state(stamp, obs.input_names, effort=u))
                    pubs[mode][1].publish(joint_state(stamp, obs.output_names, y))

            timer = pipe.probe.create_timer(1.0 / rate, send)
            pipe.spin_until(lambda: False, seconds)
            pipe.probe.destroy_timer(timer)
            for mode, node in nodes.items():
                print(mode, 'processed', node.estimator.processed, 'rejected', node.rejected)
            return {mode: np.array([x for x in rec.messages if x is not None]) / 1e6
                    for mode, rec in lags.items()}
        finally:
            pipe.executor.remove_node(second)
            second.destroy_node()


def test_publish_sample_has_lower_latency(ros_context):
    """p50 and p99 from a sample's publish to its estimate's arrival, both modes side by side."""
    lat = _latency(ros_context, 3.0)
    t50, t99 = np.percentile(lat['timer'], [50, 99])
    s50, s99 = np.percentile(lat['sample'], [50, 99])
    print(f'latency publish -> estimate, N = 8, samples at 200 Hz, observer.rate 1 kHz, '
          f'reorder_window 2 ms, 3 s, side by side: timer p50 {t50:.3f} ms p99 {t99:.3f} ms '
          f'({lat["timer"].size} estimates); sample p50 {s50:.3f} ms p99 {s99:.3f} ms '
          f'({lat["sample"].size})')
    assert lat['timer'].size > 300 and lat['sample'].size > 300
    assert s50 < t50


@pytest.mark.parametrize('timeout', [0.05, 0.005])
def test_publish_sample_runs_the_timer_as_a_watchdog_while_samples_flow(ros_context, timeout):
    """
    ``sample``: ticks at sensor_timeout / 10 while samples flow, at the full rate when stale.

    Simulated time, one sample per clock millisecond, ``sensor_timeout`` 0.05 s
    (watchdog 5 ms) or 0.005 s (10 % of it is below the period: no watchdog);
    the ticks are counted at the estimator.  The ``rate`` status counts the
    samples, then the stale ticks; a run-time switch to ``timer`` and back.
    """
    samples = _samples(400)
    watchdog = max(DT_NS, int(timeout * 1e9) // 10)
    overrides = {'modes': 8, 'qos.samples': 'reliable', 'qos.depth': 1000,
                 'observer.publish': 'sample', 'observer.sensor_timeout': timeout}
    namespace = f'watchdog{int(timeout * 1000)}'
    with Pipeline(ros_context, overrides, nodes=('observer',), namespace=namespace) as pipe:
        reliable, clock, outputs, inputs = _feed(pipe)
        estimates = pipe.record('estimate', JointState, qos=reliable, transform=lambda m: (
            stamp_to_ns(m.header.stamp), m.header.frame_id))
        obs = pipe.observer
        est = obs.estimator
        est.configure(wall_timeout=30.0)   # (stale by the sim clock only, however slow)
        ticks, tick, idle = [], est.tick, []

        def counted(now, wall=None):
            before, processed = est.time_ns, est.processed
            ticks.append(now)
            out = tick(now, wall)
            if before is None and est.processed == processed:
                idle.append(now)            # a tick before the first sample
            return out
        est.tick = counted
        assert pipe.spin_until(lambda: outputs.get_subscription_count() > 0 and len(
            pipe.probe.get_subscriptions_info_by_topic(f'/{namespace}/estimate')) > 0, 5)

        def run(part, send):
            for stamp, y, u in part:
                clock.publish(Clock(clock=ns_to_stamp(stamp)))
                assert pipe.spin_until(lambda: obs.get_clock().now().nanoseconds >= stamp, 5)
                if send:
                    seen = est.processed + est.queue_lengths['outputs']
                    inputs.publish(joint_state(stamp, obs.input_names, effort=u))
                    outputs.publish(joint_state(stamp, obs.output_names, y))
                    assert pipe.spin_until(lambda: est.processed + est.queue_lengths[
                        'outputs'] > seen and est.latest_input_ns == stamp, 5)
                else:                       # (a tick at `stamp` or none: the watchdog's)
                    pipe.spin_until(lambda: ticks and ticks[-1] >= stamp, 0.01)

        def publish_mode(value):
            from rclpy.parameter import Parameter
            assert obs.set_parameters([Parameter('observer.publish', value=value)])[0].successful

        run(samples[:200], True)
        # the `rate` status counts each sample folded in (and the ticks before the first)
        assert obs.rate.total == est.processed + len(idle) == 200 + len(idle), idle
        flowing = [t for t in ticks if samples[20][0] <= t <= samples[199][0]]
        assert obs._timer_ns == watchdog and est.stale_since is None
        assert len(flowing) <= 180 * DT_NS / watchdog + 10, len(flowing)   # 1 kHz: 180
        total = obs.rate.total
        run(samples[200:300], False)                             # silent for 100 ms
        assert est.stale_since is not None and obs._timer_ns == DT_NS
        stale_updates = obs.rate.total - total
        run(samples[300:350], True)                              # flowing again
        assert est.stale_since is None and obs._timer_ns == watchdog
        publish_mode('timer')                                    # the full rate at once
        assert obs._timer_ns == DT_NS
        run(samples[350:360], True)
        assert obs._timer_ns == DT_NS
        publish_mode('sample')
        run(samples[360:], True)
        assert obs._timer_ns == watchdog
        end = samples[-1][0]
        assert pipe.spin_until(lambda: estimates.messages and estimates.messages[-1][0] == end,
                               5)
    got = estimates.messages
    corrected = [s for s, status in got if status == 'corrected']
    open_loop = [s for s, status in got if status == 'open_loop']
    # every sample's estimate on arrival; the first after the silence waits for the
    # reorder window (2 ms, a gap), and the tick that takes it takes the next ones too;
    # in timer mode a tick may fold two samples in
    want = [s for s, _, _ in samples[:200] + samples[300:]]
    assert set(corrected) <= set(want)
    assert set(want) - set(corrected) <= {s for s, _, _ in samples[300:303] + samples[350:362]}
    last = samples[199][0]
    # stale after the timeout, noticed within the watchdog's period; then every 1 ms
    assert last + timeout * 1e9 < open_loop[0] <= last + timeout * 1e9 + watchdog + 2 * DT_NS, \
        (open_loop[0] - last) / 1e6
    assert len(open_loop) >= 100 - timeout * 1e3 - 10 and np.all(np.diff(open_loop) <= 2 * DT_NS)
    assert stale_updates == len(open_loop)                       # one per open_loop tick
