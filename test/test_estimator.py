"""Stamp-ordered streaming around the observer (no ROS: injected time)."""

from beam_observer.core.beam import BeamParameters
from beam_observer.core.estimator import NS, SampleRejected, StreamingEstimator
from beam_observer.core.modal import build_system
from beam_observer.core.observer import Observer
from beam_observer.core.plant import input_vector, InputSignal, ModalPlant
from beam_observer.studies.analysis import paper_initial_error
import numpy as np
import pytest

DT_NS = 1_000_000
SINE = [InputSignal('sine', 0, 1.0, 3.0)]


@pytest.fixture(scope='module')
def system():
    return build_system(BeamParameters(), 8)


def _samples(system, n):
    plant = ModalPlant(system, DT_NS / NS, paper_initial_error(system))
    out = []
    for k in range(n):
        u = input_vector(SINE, system.n_inputs, plant.time)
        out.append((k * DT_NS, plant.output(), u))
        plant.step(u)
    return out, plant


def test_in_order_stream_equals_direct_steps(system):
    """Streaming y_k, u_k at t_k gives exactly the Observer.step sequence."""
    samples, _ = _samples(system, 200)
    est = StreamingEstimator(Observer(system, [6.0] * 5, 1e-3), reorder_window=0.0)
    direct = Observer(system, [6.0] * 5, 1e-3)
    for stamp, y, u in samples:
        est.add_input(stamp, u, stamp)
        est.add_output(stamp, y, stamp)
        est.advance(stamp)
    for stamp, y, u in samples[:-1]:
        direct.step(y, u)
    direct.correct(samples[-1][1])
    np.testing.assert_allclose(est.observer.state, direct.state, rtol=1e-12, atol=1e-15)
    assert est.time_ns == samples[-1][0] and est.processed == 200


def test_shuffled_late_samples_within_the_window_give_the_same_estimate(system):
    """Blocks of 10 samples, shuffled and delivered up to 14 ms late, window 20 ms."""
    samples, _ = _samples(system, 300)
    ref = StreamingEstimator(Observer(system, [6.0] * 5, 1e-3), reorder_window=0.02)
    for stamp, y, u in samples:
        ref.add_input(stamp, u, stamp)
        ref.add_output(stamp, y, stamp)
        ref.advance(stamp)
    ref.advance(samples[-1][0] + 10 ** 9)
    est = StreamingEstimator(Observer(system, [6.0] * 5, 1e-3), reorder_window=0.02)
    rng = np.random.default_rng(3)
    for start in range(0, 300, 10):
        block = samples[start:start + 10]
        now = block[-1][0] + 5 * DT_NS
        for i in rng.permutation(len(block)):
            stamp, y, u = block[i]
            est.add_output(stamp, y, now)
            est.add_input(stamp, u, now)
        est.advance(now)
    est.advance(samples[-1][0] + 10 ** 9)
    np.testing.assert_array_equal(est.observer.state, ref.observer.state)
    assert est.processed == 300


def test_too_late_old_duplicate_and_future_samples_are_refused(system):
    est = StreamingEstimator(Observer(system, [6.0] * 5, 1e-3), reorder_window=0.0,
                             max_future=0.1)
    y = np.zeros(5)
    est.add_output(5 * DT_NS, y, 5 * DT_NS)
    est.advance(5 * DT_NS)
    before = est.observer.state
    with pytest.raises(SampleRejected) as err:
        est.add_output(5 * DT_NS, y, 6 * DT_NS)
    assert err.value.reason == 'duplicate'
    with pytest.raises(SampleRejected) as err:
        est.add_output(3 * DT_NS, y, 6 * DT_NS)
    assert err.value.reason == 'old'
    with pytest.raises(SampleRejected) as err:
        est.add_output(200 * DT_NS, y, 6 * DT_NS)
    assert err.value.reason == 'future'
    np.testing.assert_array_equal(est.observer.state, before)
    # within max_future: waits until due
    est.add_output(50 * DT_NS, np.ones(5), 6 * DT_NS)
    assert est.advance(7 * DT_NS) == [] and est.pending == 1
    assert len(est.advance(50 * DT_NS)) == 1


def test_queued_duplicates_are_skipped_and_counted(system):
    est = StreamingEstimator(Observer(system, [6.0] * 5, 1e-3), reorder_window=0.01)
    est.add_output(DT_NS, np.ones(5), DT_NS)
    est.add_output(DT_NS, np.ones(5), DT_NS)
    assert len(est.advance(10 ** 9)) == 1 and est.skipped_duplicates == 1


def test_gaps_are_propagated_exactly(system):
    """20 % of samples dropped: the estimate still converges (exact flow over gaps)."""
    samples, plant = _samples(system, 8000)
    est = StreamingEstimator(Observer(system, [6.0] * 5, 1e-3))
    rng = np.random.default_rng(0)
    for stamp, y, u in samples:
        est.add_input(stamp, u, stamp)
        if rng.random() > 0.2:
            est.add_output(stamp, y, stamp)
        est.advance(stamp)
    # compare with the true state at the estimate time
    truth = ModalPlant(system, DT_NS / NS, paper_initial_error(system))
    for k in range(est.time_ns // DT_NS):
        truth.step(input_vector(SINE, system.n_inputs, truth.time))
    e = np.sum((truth.state - est.observer.state) ** 2)
    assert e < 1e-9 * np.sum(paper_initial_error(system) ** 2)


def test_prediction_leaves_the_state_alone(system):
    est = StreamingEstimator(Observer(system, [6.0] * 5, 1e-3,
                                      initial_state=paper_initial_error(system)))
    est.add_output(0, np.zeros(5), 0)
    est.advance(0)
    before = est.observer.state
    xi, eta = est.predict(int(0.25 * NS))
    np.testing.assert_array_equal(est.observer.state, before)
    assert np.sum(xi ** 2 + eta ** 2) == pytest.approx(np.sum(before ** 2), rel=1e-12)


def test_outputs_wait_until_the_inputs_cover_their_stamp(system):
    """An output is not folded in while inputs up to its stamp may still arrive."""
    est = StreamingEstimator(Observer(system, [6.0] * 5, 1e-3), input_wait=0.5)
    u = np.array([1.0, 0.0, 0.0])
    est.add_input(0, u, 0)
    est.add_output(0, np.zeros(5), 0)
    assert len(est.advance(0)) == 1
    est.add_output(5 * DT_NS, np.zeros(5), 5 * DT_NS)
    assert est.advance(6 * DT_NS) == []          # inputs reach only t = 0
    est.add_input(3 * DT_NS, 2 * u, 6 * DT_NS)   # a late input, still in time
    est.add_input(5 * DT_NS, 3 * u, 6 * DT_NS)
    assert len(est.advance(6 * DT_NS)) == 1 and est.input_gaps == 0
    # compare with the exact sequence: u over [0, 3 ms), 2u over [3, 5 ms)
    ref = Observer(system, [6.0] * 5, 1e-3)
    ref.correct(np.zeros(5))
    ref.propagate(3e-3, u)
    ref.propagate(2e-3, 2 * u)
    ref.correct(np.zeros(5))
    np.testing.assert_allclose(est.observer.state, ref.state, rtol=1e-12, atol=1e-15)
    # no inputs for longer than input_wait: proceed with the held input, counted
    est.add_output(10 * DT_NS, np.zeros(5), 10 * DT_NS)
    assert est.advance(11 * DT_NS) == []
    assert len(est.advance(10 * DT_NS + NS)) == 1 and est.input_gaps == 1


def test_without_any_input_stream_outputs_do_not_wait(system):
    est = StreamingEstimator(Observer(system, [6.0] * 5, 1e-3), input_wait=0.5)
    est.add_output(DT_NS, np.zeros(5), DT_NS)
    assert len(est.advance(DT_NS)) == 1


def test_inputs_without_outputs_keep_the_queues_bounded(system):
    """
    600 000 inputs (10 min at 1 kHz) and no outputs: the queues stay short, no backlog.

    While stale the due inputs are propagated open loop as they come; before,
    every input was kept (600 000 queued, not counted in ``pending``) and the
    returning output propagated the whole backlog in one call (9.6 s here).
    """
    import time
    est = StreamingEstimator(Observer(system, [6.0] * 5, 1e-3), reorder_window=0.002,
                             input_wait=3.5, sensor_timeout=0.1)
    zero_u, zero_y = np.zeros(system.n_inputs), np.zeros(system.n_outputs)
    for k in range(100):
        est.add_input(k * DT_NS, zero_u, k * DT_NS)
        est.add_output(k * DT_NS, zero_y, k * DT_NS)
        est.advance(k * DT_NS)
    longest = 0
    for k in range(100, 600_100):
        est.add_input(k * DT_NS, zero_u, k * DT_NS)
        if k % 10 == 0:
            est.advance(k * DT_NS)
            longest = max(longest, est.pending)
    assert longest <= 0.1 * 1000 + 20, longest       # the sensor timeout's worth
    assert est.queue_lengths['outputs'] == 0 and est.pending == est.queue_lengths['inputs']
    assert est.open_loop_inputs > 599_000 and sum(est.dropped.values()) == 0
    k = 600_100
    est.add_input(k * DT_NS, zero_u, k * DT_NS)
    est.add_output(k * DT_NS, zero_y, k * DT_NS)
    start = time.perf_counter()
    done = est.advance(k * DT_NS + 2 * DT_NS)
    took = time.perf_counter() - start
    assert len(done) == 1 and est.time_ns == k * DT_NS
    assert took < 0.05, took


def test_every_queue_is_bounded_by_count_and_age(system):
    from beam_observer.core.status import OK, queue_status, WARN
    est = StreamingEstimator(Observer(system, [6.0] * 5, 1e-3), max_future=0.5,
                             queue_limit=50, queue_age=0.05, sensor_timeout=10.0)
    for k in range(100):                     # outputs up to 100 ms ahead: wait until due
        est.add_output((k + 1) * DT_NS, np.zeros(5), 0)
    assert est.queue_lengths['outputs'] == 50 and est.dropped['outputs'] == 50
    assert queue_status(est.queue_lengths, est.dropped, 50, 0.05)[0] == WARN
    # age: what waited longer than the longest legitimate wait (here 0.2 + 1 s) goes
    est = StreamingEstimator(Observer(system, [6.0] * 5, 1e-3), max_future=0.1,
                             input_wait=0.1, queue_age=0.05, sensor_timeout=100.0)
    est.add_output(0, np.zeros(5), 0)
    est.advance(0)
    assert queue_status(est.queue_lengths, est.dropped, 50, 0.05)[0] == OK
    for k in range(1, 2001):                 # not stale (timeout 100 s): inputs wait
        est.add_input(k * DT_NS, np.zeros(3), k * DT_NS)
    est.advance(2000 * DT_NS)
    assert est.queue_lengths['inputs'] == 1201 and est.dropped['inputs'] == 799


def _per_sample(est, events):
    """Replay `events` as `bag.replay` does sample by sample (arrivals at their stamps)."""
    rw, queued, folds = est.reorder_window_ns, [], []

    def release(t):
        while queued and queued[0] + rw <= t:
            for stamp, d in est.advance(queued.pop(0) + rw):
                folds.append((stamp, d, np.concatenate(est.observer.estimate())))

    for stamp, rank, value in sorted(events, key=lambda e: (e[0], e[1])):
        release(stamp)
        if rank:
            est.add_output(stamp, value, stamp)
            queued.append(stamp)
        else:
            est.add_input(stamp, value, stamp)
        if not rw:
            release(stamp)
    release(float('inf'))
    return folds


STATE = ('time_ns', 'last_output_ns', 'last_arrival_ns', 'spacing_ns', 'processed',
         'folded_since_switch', 'latest_input_ns', 'input_gaps', 'skipped_duplicates',
         'open_loop_inputs', 'nonfinite_resets', 'dropped')


@pytest.mark.parametrize('case', ['window 0', 'window 2 ms', 'inputs at 2 kHz', 'late inputs',
                                  'jitter and gaps', 'inputs after the last output',
                                  'an output that overflows the estimate'])
def test_run_at_stamps_equals_the_per_sample_path(system, case):
    """The one-pass replay path makes the per-sample path's observer calls: equal to the bit."""
    _check_one_pass(system, case, lambda: Observer(system, [6.0] * 5, 1e-3))


class _ThreeCalls:
    """An observer with only the interface's calls (no `stamp_stepper`)."""

    def __init__(self, observer):
        self._observer = observer

    def __getattr__(self, name):
        if name == 'stamp_stepper':
            raise AttributeError(name)
        return getattr(self._observer, name)


@pytest.mark.parametrize('method', ['sampled', 'zoh', 'kalman', 'three calls'])
@pytest.mark.parametrize('case', ['window 0', 'jitter and gaps', 'inputs at 2 kHz'])
def test_run_at_stamps_equals_the_per_sample_path_for_every_method(system, method, case):
    """`stamp_stepper` of every method (and the three calls without it): equal to the bit."""
    from beam_observer.core.observers import build_observer

    def make():
        if method == 'three calls':
            return _ThreeCalls(Observer(system, [6.0] * 5, 1e-3))
        return build_observer(system, method, 1e-3, [6.0] * 5, 1e-3, 1e-2)
    _check_one_pass(system, case, make)


def _check_one_pass(system, case, make_observer):
    """`run_at_stamps` against `_per_sample` on one `case` (see the callers)."""
    with np.errstate(over='ignore', invalid='ignore'):    # the overflow case, on purpose
        _compare_one_pass(system, case, make_observer)


def _compare_one_pass(system, case, make_observer):
    samples, _ = _samples(system, 400)
    rng = np.random.default_rng(3)
    out_t = [t for t, _, _ in samples]
    in_t = list(out_t)
    ys = np.array([y for _, y, _ in samples])
    us = np.array([u for _, _, u in samples])
    if case == 'inputs at 2 kHz':
        in_t = [t + off for t in out_t for off in (-DT_NS // 2, 0)]
        us = np.repeat(us, 2, axis=0) * np.tile([0.5, 1.0], len(out_t))[:, None]
    elif case == 'late inputs':            # none before the 10th output: no input to wait for
        in_t, us = in_t[10:], us[10:]
    elif case == 'jitter and gaps':
        out_t = [t + int(rng.integers(-20_000, 20_000)) + (50 * DT_NS if k > 200 else 0)
                 for k, t in enumerate(out_t)]
        in_t = list(out_t)
    elif case == 'inputs after the last output':
        in_t = in_t + [out_t[-1] + k * DT_NS for k in range(1, 6)]
        us = np.concatenate([us, us[:5]])
    elif case == 'an output that overflows the estimate':
        ys = ys.copy()
        ys[150] = 1e300
    window = 0.0 if case in ('window 0', 'an output that overflows the estimate') else 0.002

    def fresh():
        return StreamingEstimator(make_observer(), reorder_window=window)

    ref = fresh()
    folds = _per_sample(ref, [(t, 1, y) for t, y in zip(out_t, ys)]
                        + [(t, 0, u) for t, u in zip(in_t, us)])
    est = fresh()
    run = est.run_at_stamps(out_t, ys, in_t, us)
    assert run is not None and len(folds) == len(run.stamps) == len(out_t)
    for (stamp, d, state), s2, d2, state2 in zip(folds, run.stamps, run.innovations,
                                                 run.states):
        assert stamp == s2 and np.array_equal(d, d2) and np.array_equal(state, state2)
    assert list(run.fold_ns) == [t + ref.reorder_window_ns for t in out_t]
    for name in STATE:
        assert getattr(est, name) == getattr(ref, name), name
    assert np.array_equal(est.u_held, ref.u_held)
    assert [(e[0], e[3], e[2].tolist()) for e in sorted(est._inputs)] == \
        [(e[0], e[3], e[2].tolist()) for e in sorted(ref._inputs)]
    assert not est._outputs and not ref._outputs
    # and the rest of the stream continues alike
    for e in (ref, est):
        e.advance(out_t[-1] + 10 * NS)
    assert np.array_equal(est.observer.state, ref.observer.state)
    if case == 'an output that overflows the estimate':
        assert est.nonfinite_resets == ref.nonfinite_resets == 1


def test_run_at_stamps_refuses_what_needs_the_per_sample_path(system):
    """Irregular runs change nothing and return None (the caller then goes sample by sample)."""
    samples, _ = _samples(system, 50)
    t = [s for s, _, _ in samples]
    ys = np.array([y for _, y, _ in samples])
    us = np.array([u for _, _, u in samples])

    def fresh(**kw):
        return StreamingEstimator(Observer(system, [6.0] * 5, 1e-3), reorder_window=0.002,
                                  **kw)

    every_other = np.array(t[::2])
    cases = {'duplicate output stamps': (fresh(), t[:1] + t, np.vstack([ys[:1], ys]), t, us),
             'outputs not covered in time': (fresh(input_wait=0.5), t, ys, t[:-5], us[:-5]),
             'window beyond the sensor timeout': (
                 StreamingEstimator(Observer(system, [6.0] * 5, 1e-3), reorder_window=0.2),
                 t, ys, t, us),
             'queue bound': (fresh(queue_limit=1), t, ys, t, us),
             'inputs too old for the queue age': (
                 fresh(queue_age=0.0), t[10:], ys[10:], [t[0] - 3 * NS] + t,
                 np.vstack([us[:1], us])),
             'no outputs': (fresh(), [], ys[:0], t, us),
             'a non-finite output': (fresh(), t, np.where(np.arange(50)[:, None] == 7, np.nan,
                                                          ys), t, us),
             'a non-finite input': (fresh(), t, ys, t, np.where(
                 np.arange(50)[:, None] == 7, np.inf, us)),
             'outputs of another length': (fresh(), t, ys[:, 1:], t, us),
             'inputs of another length': (fresh(), t, ys, t, np.hstack([us, us])),
             'inputs at 500 Hz, window 2 ms': (fresh(), t, ys, every_other, us[::2])}
    for name, (est, out_t, y, in_t, u) in cases.items():
        before = (est.processed, est.time_ns, len(est._inputs))
        assert est.run_at_stamps(out_t, y, in_t, u) is None, name
        assert (est.processed, est.time_ns, len(est._inputs)) == before, name
    used = fresh()
    used.add_output(t[0], ys[0], t[0])
    assert used.run_at_stamps(t[1:], ys[1:], t, us) is None     # not fresh
