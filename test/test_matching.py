"""
The monitor's matching rules without ROS (`beam_observer.core.matching`).

`MatchingBuffer` against a plain list that applies the two bounds by their
definition; `SingleSource` with a fake subscription and a fake clock, the
scenarios of ``test/ros/test_monitor.py`` without sleeping.
"""

from beam_observer.core.estimator import NS
from beam_observer.core.matching import (
    arrive, buffers_status, CLEAN_RUN, error_status, HOLD, KEEP, KEEP_TIME, MatchingBuffer,
    MAX_GAP, orders_fallen, publishers_status, QUIET, share_beyond_n, SingleSource, why_stale)
from beam_observer.core.status import ERROR, OK, STALE, WARN
import numpy as np


class FakeSubscription:
    """What `SingleSource` asks of a subscription: how many publishers are matched."""

    def __init__(self, count=1):
        self.count = count

    def get_publisher_count(self):
        return self.count


class FakeClock:
    """Wall seconds that move only when told to."""

    def __init__(self):
        self.now = 100.0

    def __call__(self):
        return self.now


def _info(seq, source_ns=None):
    info = {'publication_sequence_number': seq}
    if source_ns is not None:
        info['source_timestamp'] = source_ns
    return info


def test_the_buffer_keeps_what_both_bounds_allow_as_a_list_would():
    """Random stamps in order with gaps: the kept stamps are a reference list's, drops counted."""
    rng = np.random.default_rng(3)
    keep, keep_ns = 50, int(0.2 * NS)
    buf = MatchingBuffer('estimate', keep, keep_ns, clock=FakeClock())
    reference, dropped = [], 0
    stamp = 0
    for _ in range(2000):
        stamp += int(rng.integers(1, 20)) * 1_000_000
        buf.receive(stamp, stamp)
        buf.put(stamp, stamp)
        reference.append(stamp)
        # the definition: at most `keep`, none more than keep_ns behind the newest
        while len(reference) > keep or reference[0] < stamp - keep_ns:
            reference.pop(0)
            dropped += 1
        assert list(buf.store) == reference
    assert buf.dropped == dropped > 0 and buf.newest == stamp
    buf.skip_older(reference[10])
    assert list(buf.store) == reference[10:] and buf.skipped == 10
    buf.clear()
    assert len(buf) == 0 and buf.newest is None and buf.dropped == dropped


def test_the_buffer_span_is_the_smaller_bound_at_the_rate_seen():
    """1 kHz stamps: KEEP messages are 2.048 s, more than KEEP_TIME, so the span is KEEP_TIME."""
    buf = MatchingBuffer('true_state', clock=FakeClock())
    assert buf.span() == KEEP_TIME
    for k in range(10):
        buf.receive(k * 1_000_000, 0)
        buf.put(k * 1_000_000, None)
    assert buf.span() == min(KEEP_TIME, KEEP * 1e-3)
    slow = MatchingBuffer('true_state', keep=10, clock=FakeClock())
    for k in range(5):
        slow.put(k * NS // 100, None)
    assert abs(slow.span() - 0.1) < 1e-12       # 10 messages at 100 Hz


def test_one_publisher_is_always_admitted_even_with_losses():
    """Consecutive numbers, and gaps up to MAX_GAP (lost messages), pass with one publisher."""
    src = SingleSource('estimate', FakeSubscription(1), clock=FakeClock())
    seqs = list(range(1, 50)) + [49 + MAX_GAP] + [49 + MAX_GAP + 1]
    assert all(src.admit(_info(s)) for s in seqs)
    assert src.held == 0 and not src.mixed and src.received == len(seqs)


def test_a_restart_costs_one_hold_and_interleaving_pauses_until_quiet():
    """Two matched publishers: a join holds, one jump holds, two jumps in a hold are mixing."""
    clock, sub = FakeClock(), FakeSubscription(2)
    src = SingleSource('estimate', sub, clock=clock, system_ns=lambda: 0)
    assert src.admit(_info(1000)) is False          # a publisher joined: held
    clock.now += HOLD + 0.05
    assert src.admit(_info(1001)) is True
    assert src.admit(_info(1)) is False             # went back: a restart, held
    assert all(src.admit(_info(s)) is False for s in range(2, 6))
    assert not src.mixed
    clock.now += HOLD + 0.05
    assert src.admit(_info(6)) is True and not src.mixed
    # the old stream sending again interleaves with the new one: mixing
    assert src.admit(_info(1002)) is False and src.admit(_info(7)) is False
    assert src.mixed and src.episodes == 1
    assert all(src.admit(_info(s)) is False for s in range(8, 8 + CLEAN_RUN + 1))
    clock.now += QUIET + 0.05                       # one stream alone for QUIET seconds
    assert src.admit(_info(9 + CLEAN_RUN)) is True and not src.mixed


def test_after_mixing_one_publisher_resumes_only_after_a_clean_run():
    """The other publisher gone: CLEAN_RUN messages in a row, none published while both ran."""
    clock, sub = FakeClock(), FakeSubscription(2)
    src = SingleSource('estimate', sub, clock=clock, system_ns=lambda: 5_000)
    for seq in (1, 500, 2, 501):                    # two streams interleaved
        src.admit(_info(seq, 1_000))
    assert src.mixed
    sub.count = 1
    # queued from the time both ran (source stamp before the last moment both were seen)
    assert src.admit(_info(3, 4_000)) is False and src.resuming and not src.mixed
    results = [src.admit(_info(s, 6_000)) for s in range(4, 4 + CLEAN_RUN + 2)]
    assert results == [False] * (CLEAN_RUN - 1) + [True] * 3
    # held: the 4 mixed, the 1 queued from then, the CLEAN_RUN - 1 before the run was clean
    assert not src.resuming and src.held == 4 + 1 + (CLEAN_RUN - 1)


def test_arrive_pairs_equal_stamps_and_counts_what_can_never_match():
    """Two streams, the estimate 3 samples behind: every common stamp matches once, in order."""
    true, est = MatchingBuffer('true_state', clock=FakeClock()), MatchingBuffer(
        'estimate', clock=FakeClock())
    matched = []
    for k in range(20):
        out, got = arrive(true, est, k, ('t', k), k)
        assert out in ('kept', 'match')
        if k >= 3:
            out, got = arrive(est, true, k - 3, ('e', k - 3), k)
            assert out == 'match' and got == ('t', k - 3)
            matched.append(k - 3)
    assert matched == list(range(17))
    # an estimate for a stamp the truth passed long ago (its partner was consumed)
    assert arrive(est, true, 5, ('e', 5), 30) == ('late', None) and est.late == 1
    # truths never answered (17, 18, 19 kept, then 100): skipped when 101 matches
    arrive(true, est, 100, 'a', 0)
    arrive(true, est, 101, 'b', 0)
    assert arrive(est, true, 101, 'c', 0) == ('match', 'b') and true.skipped == 4
    assert len(true) == 0 and len(est) == 0


def test_the_monitor_status_rules_level_by_level():
    """error: OK/WARN fresh, STALE with the reason; buffers: WARN on new drops only; publishers."""
    assert orders_fallen(None, None) != orders_fallen(None, None)        # nan
    assert orders_fallen(1.0, 0.0) == float('inf') and orders_fallen(100.0, 1.0) == 2.0
    assert share_beyond_n(2.0, 1.5) == 0.25 and share_beyond_n(0.0, 0.0) == 0.0
    level, message = error_status(True, 1e-3, 2.0, 0.25, 2e-3, 1e-4, 4, (0, 0), None, 0, '')
    assert level == OK and 'orders' in message
    level, message = error_status(True, 1e-3, 2.0, 0.25, 2e-3, 1e-4, 4, (0, 0), None, 3, 'x')
    assert level == WARN and message.endswith('3 messages rejected, last: x')
    level, message = error_status(False, None, 0, 0, None, None, 4, (9.0, 9.0),
                                  lambda: 'because', 0, '')
    assert level == STALE and message == 'stale: no matched stamps yet; because'

    true, est = (MatchingBuffer('true_state', keep=2, clock=FakeClock()),
                 MatchingBuffer('estimate', clock=FakeClock()))
    level, _, values, reported = buffers_status((true, est), 0)
    assert level == OK and reported == 0 and values['keep'] == KEEP
    for k in range(5):
        arrive(true, est, k, k, k)
    level, message, values, reported = buffers_status((true, est), reported)
    assert level == WARN and reported == 3 == values['true_state.dropped']
    assert '3 unmatched messages dropped' in message
    assert buffers_status((true, est), reported)[0] == OK            # none new since

    sources = {'true_state': SingleSource('true_state', FakeSubscription(1)),
               'estimate': SingleSource('estimate', FakeSubscription(2))}
    level, message, values = publishers_status(sources, lambda topic: 'a, b')
    assert level == WARN and values['estimate.names'] == 'a, b' and 'one stream' in message
    sources['estimate'].mixed = True
    assert publishers_status(sources, lambda topic: 'a, b')[0] == ERROR
    assert why_stale(sources, (true, est), 0.0, 0.0, 0, 1.0).startswith('matching paused')
    sources['estimate'].mixed = False
    sources['estimate'].subscription.count = 1
    assert publishers_status(sources, None)[:2] == (OK, 'one publisher (or none) per topic')
    # nothing on estimate for 5 s of wall time
    assert why_stale(sources, (true, est), 0.0, 5.0, 4, 1.0) == (
        'no usable estimate: nothing received')
