"""
Estimation policy in the ROS-free streaming estimator (issue 11.3, issue 13 ``observer.publish``).

Status rules, staleness, the time-jump reset, ``configure`` and the two
publishing modes, driven with injected time: no middleware.
"""

from beam_observer.config.settings import Settings
from beam_observer.core.beam import BeamParameters
from beam_observer.core.errors import ParameterError
from beam_observer.core.estimator import (
    Estimate, NS, SampleRejected, STATUSES, StreamingEstimator, WALL_STALE_MIN)
from beam_observer.core.modal import build_system
from beam_observer.core.observer_base import ModalObserver, OBSERVER_INTERFACE, ObserverInterface
from beam_observer.core.observers import build_observer
from beam_observer.core.pacing import tick_period_ns, updates, WATCHDOG_MAX
from beam_observer.studies.samples import plant_samples
from hypothesis import given, HealthCheck, settings, strategies as st
import numpy as np
import pytest

DT_NS = 1_000_000
SYSTEM = build_system(BeamParameters(), 8)
OBSERVERS = {m: build_observer(SYSTEM, m, DT_NS / NS, [6.0] * 5, [1e-3], 0.1)
             for m in ('sampled', 'zoh', 'kalman')}
# (t_k, y_k, u_k) of the modal plant of SYSTEM under a 3 Hz sine on the body force
SAMPLES = [(stamp, y, u) for stamp, u, y, _, _ in plant_samples(
    Settings({'modes': 8, 'plant.input.kind': 'sine', 'plant.input.amplitude': 1.0,
              'plant.input.frequency': 3.0}), 60 * DT_NS / NS, DT_NS / NS, t0_ns=0)]


def _estimator(method='sampled', **rules):
    est = StreamingEstimator(OBSERVERS[method])        # resets the observer
    est.configure(**rules)
    return est


def test_every_method_implements_the_written_interface():
    """The protocol holds for all three, through one base; the node's probe is gone."""
    for obs in OBSERVERS.values():
        assert isinstance(obs, ObserverInterface) and isinstance(obs, ModalObserver)
        assert all(hasattr(obs, name) for name in OBSERVER_INTERFACE)
    assert not isinstance(object(), ObserverInterface)
    OBSERVERS['kalman'].set_gains([6.0] * 5)              # validated, unused: no error
    with pytest.raises(ParameterError):
        OBSERVERS['kalman'].set_gains([6.0] * 4)
    import importlib.util                 # the node's source, not the node: no rclpy here
    with open(importlib.util.find_spec('beam_observer.ros.observer_node').origin) as fh:
        assert 'hasattr' not in fh.read()


def test_status_rules():
    """Nothing before a sample; corrected; predicted; open_loop or held when stale."""
    est = _estimator(sensor_timeout=0.01)
    assert est.tick(0, 0.0).estimate is None                 # nothing folded in yet
    stamp, y, u = SAMPLES[0]
    est.add_input(stamp, u, stamp)
    est.add_output(stamp, y, stamp, 0.0)
    tick = est.tick(stamp, 0.0)
    assert tick.estimate.status == 'corrected' and tick.estimate.stamp_ns == stamp
    assert [s for s, _ in tick.innovations] == [stamp]
    np.testing.assert_array_equal(tick.innovations[0][1], y - SYSTEM.c1 @ np.zeros(8))
    assert est.tick(stamp + DT_NS, 0.001).estimate is None   # fresh, nothing new: silent
    # stale (clock): open-loop prediction at now, or the held estimate at its stamp
    now = stamp + 20 * DT_NS
    tick = est.tick(now, 0.02)
    assert tick.estimate.status == 'open_loop' and tick.estimate.stamp_ns == now
    assert ('stale', tick.events[-1][1]) == tick.events[-1]
    xi, eta = est.predict(now)
    np.testing.assert_array_equal(tick.estimate.xi, xi)
    est.configure(stale_behavior='hold')
    tick = est.tick(now + DT_NS, 0.021)
    assert tick.estimate.status == 'held' and tick.estimate.stamp_ns == stamp
    # outputs flowing again, predicted to the current time
    est.configure(predict_to_current_time=True)
    _, y, u = SAMPLES[1]
    est.add_input(stamp + 21 * DT_NS, u, now)
    est.add_output(stamp + 21 * DT_NS, y, now + 2 * DT_NS, 0.022)
    tick = est.tick(now + 2 * DT_NS, 0.022)
    assert tick.estimate.status == 'predicted' and tick.estimate.stamp_ns == now + 2 * DT_NS
    assert ('flowing', 'outputs flowing again') in tick.events
    assert set(STATUSES) == {'corrected', 'predicted', 'open_loop', 'held'}


def test_waiting_for_inputs_longer_than_the_sensor_timeout_publishes_the_stale_estimate():
    est = _estimator(sensor_timeout=0.005, input_wait=1.0)
    for stamp, y, u in SAMPLES[:2]:
        est.add_input(stamp, u, stamp)
        est.add_output(stamp, y, stamp, stamp / NS)
        est.tick(stamp, stamp / NS)
    stamp, y, _ = SAMPLES[2]
    est.add_output(stamp, y, stamp, stamp / NS)            # its input never comes
    assert est.tick(stamp + 3 * DT_NS, stamp / NS).estimate is None
    tick = est.tick(stamp + 10 * DT_NS, stamp / NS + 0.003)
    assert tick.estimate.status == 'open_loop' and est.waiting_for_inputs(stamp + 10 * DT_NS)


def test_stopped_clock_goes_stale_on_the_wall_clock_after_the_floor():
    """The clock stops: stale after WALL_STALE_MIN of wall time, not after sensor_timeout."""
    est = _estimator(sensor_timeout=0.1)
    stamp, y, u = SAMPLES[0]
    est.add_input(stamp, u, stamp)
    est.add_output(stamp, y, stamp, 100.0)
    est.tick(stamp, 100.0)
    # a healthy stream stalled 0.3 s by the scheduler, or slowed by sim time: not stale
    assert not est.stale(stamp, 100.0 + 0.3)
    assert est.stale(stamp, 100.0 + WALL_STALE_MIN + 1e-3)
    est.configure(wall_timeout=0.2)
    assert est.stale(stamp, 100.0 + 0.25)
    assert not est.stale(stamp, 100.0 + 0.15)


def test_clock_jumping_back_resets_and_says_so():
    est = _estimator()
    for stamp, y, u in SAMPLES[:5]:
        est.add_input(stamp, u, stamp)
        est.add_output(stamp, y, stamp, 0.0)
        est.tick(stamp, 0.0)
    assert est.processed == 5
    tick = est.tick(DT_NS, 1.0)
    kinds = [k for k, _ in tick.events]
    assert kinds[0] == 'time_jump' and est.reset_count == 1 and est.processed == 0
    assert 'estimate reset' in est.last_reset and est.last_reset_wall == 1.0
    np.testing.assert_array_equal(est.observer.state, np.zeros(16))
    # a sample stamped before the jump point is accepted again after the reset
    stamp, y, u = SAMPLES[0]
    est.add_input(stamp, u, DT_NS)
    est.add_output(stamp, y, DT_NS, 1.0)
    assert est.tick(2 * DT_NS, 1.001).estimate.status == 'corrected'


def test_configure_is_all_or_nothing():
    est = _estimator(reorder_window=0.002)
    for bad in ({'publish': 'fast'}, {'stale_behavior': 'guess'}, {'max_future': -1.0},
                {'reorder_window': float('nan')}, {'wall_timeout': float('inf')}):
        with pytest.raises(ParameterError):
            est.configure(**{'reorder_window': 0.004, 'publish': 'sample', **bad})
        assert est.reorder_window_ns == 2_000_000 and est.publish == 'timer'


def _run(est, arrivals, ticks, collect):
    """Replay `arrivals` (time, order, kind, stamp, value) and `ticks`; collect estimates."""
    events = sorted([(t, 0, o, kind, stamp, v) for t, o, kind, stamp, v in arrivals]
                    + [(t, 1, 0, 'tick', None, None) for t in ticks], key=lambda e: e[:3])
    for t, _, _, kind, stamp, value in events:
        if kind == 'tick':
            tick = est.tick(t, t / NS)
        elif kind == 'y':
            est.add_output(stamp, value, t, t / NS)
            tick = est.take_arrivals(t, t / NS)
        else:
            est.add_input(stamp, value, t)
            tick = est.take_arrivals(t, t / NS)
        if tick is not None and tick.estimate is not None \
                and tick.estimate.status == 'corrected':
            e = tick.estimate
            collect[e.stamp_ns] = (e.xi.copy(), e.eta.copy())
    return collect


def _in_order(method, n, publish='timer', window_ns=0):
    est = _estimator(method, reorder_window=window_ns / NS, publish=publish)
    arrivals = []
    for k, (stamp, y, u) in enumerate(SAMPLES[:n]):
        arrivals += [(stamp, 2 * k, 'u', stamp, u), (stamp, 2 * k + 1, 'y', stamp, y)]
    ticks = [s + window_ns for s, _, _ in SAMPLES[:n]] + [SAMPLES[n - 1][0] + window_ns + NS]
    got = _run(est, arrivals, ticks, {})
    return est.observer.state, got


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(method=st.sampled_from(['sampled', 'zoh', 'kalman']),
       n=st.integers(5, 40),
       delays=st.lists(st.tuples(st.integers(0, 8 * DT_NS), st.integers(0, 8 * DT_NS)),
                       min_size=40, max_size=40),
       order=st.randoms(use_true_random=False),
       tick_ms=st.integers(1, 6))
def test_any_interleaving_within_the_window_gives_the_in_order_result_bit_for_bit(
        method, n, delays, order, tick_ms):
    """Outputs and inputs late by up to the window, any order and tick period: same bits."""
    window = 8 * DT_NS
    ref_state, ref = _in_order(method, n)
    est = _estimator(method, reorder_window=window / NS)
    keys = list(range(2 * n))
    order.shuffle(keys)                                   # ties at one instant: any order
    arrivals = []
    for k, (stamp, y, u) in enumerate(SAMPLES[:n]):
        dy, du = delays[k]
        arrivals += [(stamp + du, keys[2 * k], 'u', stamp, u),
                     (stamp + dy, keys[2 * k + 1], 'y', stamp, y)]
    end = SAMPLES[n - 1][0] + window + NS
    got = _run(est, arrivals, range(0, end + 1, tick_ms * DT_NS), {})
    assert est.processed == n and est.input_gaps == 0
    np.testing.assert_array_equal(est.observer.state, ref_state)
    assert got and set(got) <= set(ref)
    for stamp, (xi, eta) in got.items():
        np.testing.assert_array_equal(xi, ref[stamp][0])
        np.testing.assert_array_equal(eta, ref[stamp][1])


@pytest.mark.parametrize('method', ['sampled', 'zoh', 'kalman'])
def test_publish_sample_gives_the_timer_estimates_at_once(method):
    """``publish: sample``: every stamp, the timer's estimate (exactly), at its arrival."""
    window = 2 * DT_NS
    timer_state, timer = _in_order(method, 50, 'timer', window)
    est = _estimator(method, reorder_window=window / NS, publish='sample')
    published = {}
    for stamp, y, u in SAMPLES[:50]:
        est.add_input(stamp, u, stamp)
        assert est.take_arrivals(stamp, stamp / NS) is None      # no output queued
        est.add_output(stamp, y, stamp, stamp / NS)
        tick = est.take_arrivals(stamp, stamp / NS)               # on arrival, no window
        assert tick.estimate.stamp_ns == stamp and tick.estimate.status == 'corrected'
        published[stamp] = (tick.estimate.xi.copy(), tick.estimate.eta.copy())
        tick = est.tick(stamp + DT_NS // 2, stamp / NS)           # the timer: nothing more
        assert tick.estimate is None
    assert set(published) == set(timer) and len(published) == 50
    for stamp, (xi, eta) in published.items():
        np.testing.assert_array_equal(xi, timer[stamp][0])
        np.testing.assert_array_equal(eta, timer[stamp][1])
    np.testing.assert_array_equal(est.observer.state, timer_state)


def test_publish_sample_waits_the_window_only_after_a_gap_or_for_inputs():
    """Out of order (0, 1, 3, 2): 3 waits (a gap that 2 may fill), then both go at once."""
    est = _estimator(reorder_window=0.005, publish='sample')
    (t0, y0, u0), (t1, y1, u1), (t2, y2, u2), (t3, y3, u3) = SAMPLES[:4]
    for stamp, u in ((t0, u0), (t1, u1), (t2, u2), (t3, u3)):
        est.add_input(stamp, u, t3)
    for stamp, y in ((t0, y0), (t1, y1)):
        est.add_output(stamp, y, t3, 0.0)
        assert [s for s, _ in est.take_arrivals(t3, 0.0).innovations] == [stamp]
    est.add_output(t3, y3, t3, 0.0)
    assert est.take_arrivals(t3, 0.0) is None and est.queue_lengths['outputs'] == 1  # a gap
    est.add_output(t2, y2, t3, 0.0)
    tick = est.take_arrivals(t3, 0.0)
    assert [s for s, _ in tick.innovations] == [t2, t3] and tick.estimate.stamp_ns == t3
    _, ref = _in_order('sampled', 4)
    np.testing.assert_array_equal(tick.estimate.xi, ref[t3][0])
    # after a gap with nothing to fill it, the timer takes it once the window has passed
    t5, y5, _ = SAMPLES[5]
    est.add_input(t5, u3, t5)
    est.add_output(t5, y5, t5, 0.0)
    assert est.take_arrivals(t5, 0.0) is None
    assert est.tick(t5 + 4 * DT_NS, 0.0).estimate is None
    assert est.tick(t5 + 5 * DT_NS, 0.0).estimate.stamp_ns == t5
    # an output the inputs do not cover waits for them, then goes on the input's arrival
    t6, y6, u6 = SAMPLES[6]
    est.add_output(t6, y6, t6, 0.0)
    assert est.take_arrivals(t6, 0.0) is None
    est.add_input(t6, u6, t6)
    assert est.take_arrivals(t6, 0.0).estimate.stamp_ns == t6


def test_estimate_is_a_plain_record():
    e = Estimate(1, np.zeros(2), np.ones(2), 'held')
    assert e.stamp_ns == 1 and e.status == 'held'


def _stream_state(method, fusable=True, n=40):
    obs = OBSERVERS[method]
    est = StreamingEstimator(obs)
    obs._fusable = fusable
    published = []
    try:
        for stamp, y, u in SAMPLES[:n]:
            est.add_input(stamp, u, stamp)
            est.add_output(stamp, y, stamp, 0.0)
            published.append(est.tick(stamp, 0.0).estimate.xi.copy())
        return est.observer.state, published
    finally:
        obs._fusable = True


@pytest.mark.parametrize('method', ['sampled', 'kalman'])
def test_the_estimator_runs_the_fused_step_the_benchmark_times(method):
    """Nominal samples, input held: bit for bit ``step`` (the benchmark's call), not the split."""
    got, published = _stream_state(method)
    fused = build_observer(SYSTEM, method, DT_NS / NS, [6.0] * 5, [1e-3], 0.1)
    split = build_observer(SYSTEM, method, DT_NS / NS, [6.0] * 5, [1e-3], 0.1)
    for k, (_, y, u) in enumerate(SAMPLES[:40]):
        split.correct(y)
        # the published corrected estimate at t_k is the split path's, to round-off
        np.testing.assert_allclose(published[k], split.xi, rtol=0,
                                   atol=1e-13 * np.abs(split.xi).max())
        split.propagate(DT_NS / NS, u)
        if k < 39:
            fused.step(y, u)
    fused.correct(SAMPLES[39][1])
    np.testing.assert_array_equal(got, fused.state)
    # control: the split path through the estimator differs from it in the last bits
    split_got, _ = _stream_state(method, fusable=False)
    assert not np.array_equal(split_got, fused.state)
    np.testing.assert_allclose(split_got, got, rtol=0, atol=1e-13 * np.abs(got).max())


# -- publish: sample, the timer as a watchdog (`tick_period_ns`) --------------------
LONG = [(stamp, y, u) for stamp, u, y, _, _ in plant_samples(
    Settings({'modes': 8, 'plant.input.kind': 'sine', 'plant.input.amplitude': 1.0,
              'plant.input.frequency': 3.0}), 0.4, DT_NS / NS, t0_ns=0)]


def test_tick_period_is_the_watchdog_only_while_samples_flow_in_order():
    """The rule of `tick_period_ns`, state by state."""
    est = _estimator(publish='sample', sensor_timeout=0.1)
    assert tick_period_ns(est, DT_NS, 0) == DT_NS                 # before the first sample
    (t0, y0, u0), (t1, y1, u1), (t2, y2, u2), (t3, y3, u3) = LONG[:4]
    est.add_input(t0, u0, t0)
    est.add_output(t0, y0, t0, 0.0)
    est.take_arrivals(t0, 0.0)
    assert tick_period_ns(est, DT_NS, t0) == 10 * DT_NS            # sensor_timeout / 10
    # an output just arrived ahead of its input: the input's arrival will take it
    est.add_output(t1, y1, t1, 0.0)
    assert est.take_arrivals(t1, 0.0) is None
    assert tick_period_ns(est, DT_NS, t1) == 10 * DT_NS
    assert tick_period_ns(est, DT_NS, t1 + DT_NS // 2 + 1) == DT_NS  # it has waited
    est.add_input(t1, u1, t1)
    est.take_arrivals(t1 + DT_NS, 0.0)
    assert tick_period_ns(est, DT_NS, t1 + DT_NS) == 10 * DT_NS
    # after a gap (t2 lost): t3 waits for the window, which only a tick can end
    est.add_input(t3, u3, t3)
    est.add_output(t3, y3, t3, 0.0)
    assert est.take_arrivals(t3, 0.0) is None
    assert tick_period_ns(est, DT_NS, t3) == DT_NS
    est.tick(t3 + 2 * DT_NS, 0.0)
    assert est.queue_lengths['outputs'] == 0 and tick_period_ns(est, DT_NS, t3) == 10 * DT_NS
    # stale until a tick sees the outputs again
    est.tick(t3 + 200 * DT_NS, 0.2)
    assert est.stale_since is not None and tick_period_ns(est, DT_NS, t3 + 200 * DT_NS) == DT_NS
    # bounds: capped at WATCHDOG_MAX, never faster than the nominal period, timer mode
    est = _estimator(publish='sample', sensor_timeout=5.0)
    est.add_input(t0, u0, t0)
    est.add_output(t0, y0, t0, 0.0)
    est.take_arrivals(t0, 0.0)
    assert tick_period_ns(est, DT_NS, t0) == WATCHDOG_MAX * NS
    assert tick_period_ns(est, int(0.5 * NS), t0) == int(0.5 * NS)
    est.configure(sensor_timeout=0.005)
    assert tick_period_ns(est, DT_NS, t0) == DT_NS                 # 0.5 ms < 1 ms
    est.configure(sensor_timeout=0.1, publish='timer')
    assert tick_period_ns(est, DT_NS, t0) == DT_NS


def _paced(est, arrivals, end_ns, period_ns, paced=True):
    """
    Run `est` with a timer as rcl runs one, paced by `tick_period_ns` (else always `period_ns`).

    rcl computes a timer's next call at the call, from the period it has then;
    a change of period applies from the next call, and ``reset`` (done when the
    period gets shorter, as the node does) starts it from now.  Returns the
    published estimates ``[(time, status, stamp, xi, eta)]``, the tick times, the
    rejected samples and ``{stamp: (time, innovation)}`` of the outputs folded in.
    """
    arrivals = sorted(arrivals, key=lambda a: a[:2])
    published, ticks, rejected, folded = [], [], [], {}
    period, next_tick, i = period_ns, period_ns, 0

    def note(t, tick):
        for stamp, innovation in (() if tick is None else tick.innovations):
            folded[stamp] = (t, innovation)
        if tick is not None and tick.estimate is not None:
            e = tick.estimate
            published.append((t, e.status, e.stamp_ns, e.xi.copy(), e.eta.copy()))

    def pace(t):
        nonlocal period, next_tick
        want = tick_period_ns(est, period_ns, t) if paced else period_ns
        if want < period:
            next_tick = t + want
        period = want

    while True:
        t_arrival = arrivals[i][0] if i < len(arrivals) else None
        if t_arrival is not None and t_arrival < next_tick:
            _, _, kind, stamp, value = arrivals[i]
            i += 1
            try:
                if kind == 'y':
                    est.add_output(stamp, value, t_arrival, t_arrival / NS)
                else:
                    est.add_input(stamp, value, t_arrival)
            except SampleRejected as err:
                rejected.append((kind, stamp, err.reason))
            note(t_arrival, est.take_arrivals(t_arrival, t_arrival / NS))
            pace(t_arrival)
            continue
        t = next_tick
        if t > end_ns:
            return published, ticks, rejected, folded
        next_tick = t + period
        ticks.append(t)
        note(t, est.tick(t, t / NS))
        pace(t)


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(method=st.sampled_from(['sampled', 'zoh', 'kalman']),
       lost=st.sets(st.integers(1, 299), max_size=12),
       late=st.dictionaries(st.integers(3, 299), st.tuples(st.integers(0, 3 * DT_NS),
                                                           st.integers(0, 3 * DT_NS)),
                            max_size=40),
       offset=st.integers(0, DT_NS - 1))
def test_the_paced_timer_publishes_what_the_full_rate_timer_does(method, lost, late, offset):
    """
    Lost and late samples, any phase: what a tick every period gives, bit for bit.

    Lost outputs, late outputs and inputs (each topic in order): the same samples
    folded in, the same innovations and estimates as with a tick every period, each
    a few periods later at most, with a third of the ticks or fewer.
    """
    window, timeout = 2 * DT_NS, 0.1
    arrivals, t_y, t_u = [], 0, 0
    for k, (stamp, y, u) in enumerate(LONG[:300]):
        dy, du = late.get(k, (0, 0))
        # each topic has one publisher: its samples arrive in order (DDS keeps it)
        t_u = max(t_u, stamp + offset + du)
        arrivals.append((t_u, 2 * k, 'u', stamp, u))
        if k not in lost:
            t_y = max(t_y, stamp + offset + dy)
            arrivals.append((t_y, 2 * k + 1, 'y', stamp, y))
    end = LONG[299][0] + 20 * DT_NS
    runs = {}
    for paced in (False, True):
        est = _estimator(method, reorder_window=window / NS, publish='sample',
                         sensor_timeout=timeout)
        runs[paced] = _paced(est, arrivals, end, DT_NS, paced)
        assert est.queue_lengths['outputs'] == 0
    (ref, ref_ticks, ref_rejected, ref_folded), (got, got_ticks, rejected, folded) = \
        runs[False], runs[True]
    # (an output later than the window after its successor is refused, in both)
    assert rejected == ref_rejected
    assert sorted(folded) == sorted(ref_folded) and len(folded) >= 300 - len(lost) - len(late)
    for stamp, (t, innovation) in folded.items():
        t_ref, innovation_ref = ref_folded[stamp]
        np.testing.assert_array_equal(innovation, innovation_ref)
        # a waiting output sets the full rate at the next arrival: one period late at
        # most, or the 3 ms that both topics may fall silent (the watchdog: 10 ms)
        assert t <= t_ref + 4 * DT_NS
    # every estimate published is the one at its stamp, bit for bit, whenever the tick
    # came (two samples folded at one tick publish the second's only)
    assert all(p[1] == 'corrected' for p in got + ref) and len(got) >= len(folded) / 2
    ref_at = {p[2]: p for p in ref}
    common = [p for p in got if p[2] in ref_at]
    assert len(common) >= len(got) - 2 * (len(lost) + len(late))
    for _, _, stamp, xi, eta in common:
        np.testing.assert_array_equal(xi, ref_at[stamp][3])
        np.testing.assert_array_equal(eta, ref_at[stamp][4])
    assert len(got_ticks) < len(ref_ticks) / 3


def test_the_paced_timer_notices_staleness_within_a_tenth_of_the_timeout():
    """A silence of 0.1 s: open_loop at the full rate within timeout / 10, then flowing."""
    timeout = 0.02
    arrivals = []
    for k, (stamp, y, u) in enumerate(LONG[:300]):
        if 100 <= k < 200:
            continue                                  # the sensors fall silent
        arrivals += [(stamp, 2 * k, 'u', stamp, u), (stamp, 2 * k + 1, 'y', stamp, y)]
    end = LONG[299][0] + 5 * DT_NS
    runs = {}
    for paced in (False, True):
        est = _estimator(publish='sample', sensor_timeout=timeout)
        runs[paced] = _paced(est, arrivals, end, DT_NS, paced)[0]

    def open_loop(published):
        return [t for t, status, *_ in published if status == 'open_loop']

    ref, got = open_loop(runs[False]), open_loop(runs[True])
    last = LONG[99][0]
    assert ref[0] > last + timeout * NS and got[0] >= ref[0]
    assert got[0] - ref[0] <= timeout * NS / 10 + DT_NS
    assert np.all(np.diff(got) == DT_NS)                 # then at the full rate
    assert len(ref) - len(got) <= timeout * NS / 10 / DT_NS + 1
    # flowing again: the samples after the silence are published when they were before
    # (the first after the window, a gap; the others on arrival)
    after, ref_after = ([(t, s) for t, status, s, *_ in run if status == 'corrected' and s > last]
                        for run in (runs[True], runs[False]))
    assert after == ref_after and len(after) >= 98
    assert all(t == s for t, s in after[2:])


def test_publish_sample_resets_a_non_finite_estimate_before_publishing_it():
    """Outputs so large that the state overflows: the initial guess goes out, with the event."""
    est = _estimator(publish='sample')
    (t0, y0, u0), (t1, _, u1) = LONG[:2]
    est.add_input(t0, u0, t0)
    est.add_output(t0, y0, t0, 0.0)
    est.take_arrivals(t0, 0.0)
    est.add_input(t1, u1, t1)
    est.add_output(t1, np.full_like(y0, 1e308), t1, 0.0)
    with np.errstate(over='ignore', invalid='ignore'):
        tick = est.take_arrivals(t1, 0.0)
    assert est.nonfinite_resets == 1 and [k for k, _ in tick.events] == ['nonfinite']
    assert np.all(np.isfinite(tick.estimate.xi)) and np.all(np.isfinite(tick.estimate.eta))
    np.testing.assert_array_equal(tick.estimate.xi, np.zeros(8))


def test_the_rate_counts_samples_in_sample_mode_and_ticks_in_timer_mode():
    """`updates`: sample mode counts samples folded in, ticks only while none flows."""
    est = _estimator(publish='sample', sensor_timeout=0.01)
    assert updates(est, est.tick(0, 0.0), timer=True) == 1          # before the first sample
    assert updates(est, None, timer=False) == 0
    (t0, y0, u0), (t1, y1, u1), _, (t3, y3, u3), (t4, y4, u4) = LONG[:5]
    for stamp, y, u in ((t0, y0, u0), (t1, y1, u1)):
        est.add_input(stamp, u, stamp)
        est.add_output(stamp, y, stamp, 0.0)
        assert updates(est, est.take_arrivals(stamp, 0.0), timer=False) == 1
    assert updates(est, est.tick(t1 + DT_NS // 2, 0.0), timer=True) == 0   # nothing to do
    for stamp, y, u in ((t3, y3, u3), (t4, y4, u4)):               # t2 lost: both wait
        est.add_input(stamp, u, stamp)
        est.add_output(stamp, y, stamp, 0.0)
        assert est.take_arrivals(stamp, 0.0) is None
    assert updates(est, est.tick(t4 + 2 * DT_NS, 0.0), timer=True) == 2    # two samples
    tick = est.tick(t4 + 20 * DT_NS, 0.02)                          # stale: open_loop
    assert tick.estimate.status == 'open_loop' and updates(est, tick, timer=True) == 1
    est.configure(publish='timer')
    assert updates(est, est.tick(t4 + 21 * DT_NS, 0.021), timer=True) == 1
    assert updates(est, None, timer=False) == 0
