"""``play``'s pacing and ``/clock`` without ROS: `beam_observer.recorded.playback` (19.2, 23.2)."""

from fractions import Fraction

from beam_observer.recorded.errors import BagError
from beam_observer.recorded.playback import check_rate, CLOCK_MAX_NS, Pacer
import numpy as np
import pytest

NS = 10**9


class FakeTime:
    """A wall clock that moves only when slept on (plus a random overshoot, as a real one)."""

    def __init__(self, seed=0, overshoot_ns=300_000, cost_ns=20_000):
        self.t = 5 * NS
        self.slept = []
        self.rng = np.random.default_rng(seed)
        self.overshoot, self.cost = overshoot_ns, cost_ns

    def now_ns(self):
        self.t += int(self.rng.integers(0, self.cost + 1))      # the loop's own cost
        return self.t

    def sleep(self, seconds):
        assert seconds >= 0
        self.slept.append(seconds)
        self.t += int(seconds * NS) + int(self.rng.integers(0, self.overshoot))


def many_per_time(times=725, per_time=5, seed=3):
    """Log times as a sim-time recording has them: several messages per time, ~1-9 ms apart."""
    rng = np.random.default_rng(seed)
    t = 7 * NS + int(rng.integers(0, NS))
    out = []
    for _ in range(times):
        t += int(rng.integers(1_000_000, 9_000_000))
        out += [(t, (t, k)) for k in range(int(rng.integers(1, per_time + 1)))]
    return out


def play(messages, rate=1.0, clock=True, **kw):
    fake = FakeTime()
    events, lines = [], []
    pacer = Pacer(rate, now_ns=fake.now_ns, sleep=fake.sleep, log=lines.append, **kw)
    counts = pacer.run(((t, (t, it)) for t, it in messages),
                       lambda item: events.append(('msg', item[0], fake.t)),
                       (lambda t: events.append(('clock', t))) if clock else None)
    return counts, events, lines, fake


@pytest.mark.parametrize('rate', [1.0, 2.0, 0.37, 3.3, 1 / 3])
def test_clock_never_steps_back_and_reads_each_message_time_exactly(rate):
    messages = many_per_time()
    counts, events, _, fake = play(messages, rate)
    assert counts.sent == len(messages) and counts.jumps == counts.unclockable == 0
    clocks = [e[1] for e in events if e[0] == 'clock']
    assert all(type(t) is int for t in clocks)
    assert all(b > a for a, b in zip(clocks, clocks[1:])), 'the clock stepped back or repeated'
    last = None
    for kind, t, *_ in events:
        if kind == 'clock':
            last = t
        else:
            assert last == t, (last, t)      # /clock reads the message's time exactly
    assert set(clocks) >= {t for t, _ in messages}
    # the wall time from the first message to the last is the bag's span over the rate
    # (late by at most one sleep's overshoot: the schedule is anchored, lateness does not add)
    walls = [e[2] for e in events if e[0] == 'msg']
    span = (messages[-1][0] - messages[0][0]) / rate
    assert span <= walls[-1] - walls[0] < span + 1_000_000


def test_between_messages_the_clock_runs_at_clock_hz():
    """Messages 0.5 s apart, /clock at 40 Hz: about 20 values per gap, evenly spread."""
    messages = [(NS + k * NS // 2, k) for k in range(9)]
    counts, events, _, _ = play(messages, 1.0, clock_hz=40.0)
    per_gap, current = [], 0
    for e in events[1:]:
        if e[0] == 'msg':
            per_gap.append(current)
            current = 0
        else:
            current += 1
    assert all(19 <= n <= 21 for n in per_gap[1:]), per_gap
    clocks = [e[1] for e in events if e[0] == 'clock']
    steps = np.diff(clocks)
    assert np.all(steps > 0) and np.median(steps) == pytest.approx(NS / 40, rel=0.05)


def test_no_message_is_published_early():
    messages = many_per_time(200)
    fake = FakeTime(cost_ns=0)        # the first message goes out at the anchor
    wall = []
    Pacer(0.5, now_ns=fake.now_ns, sleep=fake.sleep, log=lambda _: None).run(
        messages, lambda item: wall.append((fake.t, item[0])))
    (w0, t0) = wall[0]
    assert all(w - w0 >= (t - t0) * 2 for w, t in wall)


@pytest.mark.parametrize('clock', [False, True])
def test_a_time_jump_beyond_the_bound_is_reported_and_skipped(clock):
    """An hour (or 2^63 ns) between two messages: no long sleep, one line, all played."""
    base = [(NS + k * 1_000_000, k) for k in range(20)]
    later = [(base[-1][0] + 3600 * NS + k * 1_000_000, 20 + k) for k in range(20)]
    far = [(2**63 - 1, 40)]
    counts, events, lines, fake = play(base + later + far, clock=clock)
    assert max(fake.slept) <= 0.1 and sum(fake.slept) < 0.2, (max(fake.slept), sum(fake.slept))
    sent = [e[1] for e in events if e[0] == 'msg']
    if clock:       # 2^63 ns is past what builtin_interfaces/Time carries: skipped, said so
        assert counts.jumps == 1 and counts.unclockable == 1 and len(sent) == 40
        assert 'outside what /clock can carry' in lines[-1]
    else:
        assert counts.jumps == 2 and len(sent) == 41
    assert lines[0].startswith('bag time jumps 3600 s after message 20 (more than 60 s)')
    assert all(line.isprintable() for line in lines)
    assert sent == sorted(sent)
    if clock:
        clocks = [e[1] for e in events if e[0] == 'clock']
        assert clocks == sorted(set(clocks)) and clocks[-1] <= CLOCK_MAX_NS


def test_a_smaller_bound_skips_smaller_jumps():
    messages = [(NS, 0), (NS + 2 * NS, 1), (NS + 2 * NS + 10**6, 2)]
    counts, _, lines, fake = play(messages, clock=False, max_gap=1.0)
    assert counts.jumps == 1 and sum(fake.slept) < 0.01
    counts, _, _, fake = play(messages, clock=False, max_gap=5.0)
    assert counts.jumps == 0 and sum(fake.slept) >= 2.0


@pytest.mark.parametrize('rate', [1e-300, 0.0, -1.0, float('nan'), float('inf'), 1e4, 9.9e-4,
                                  True, '2'])
def test_a_rate_outside_the_range_is_refused_in_one_line(rate):
    with pytest.raises(BagError) as err:
        check_rate(rate)
    text = str(err.value)
    assert text.startswith('--rate ') and '\n' not in text and text.isprintable()


def test_the_range_ends_are_accepted_exactly():
    assert check_rate(1e-3) == Fraction(1, 1000) and check_rate(1e3) == 1000
    assert check_rate(0.37) == Fraction(37, 100) and check_rate(1) == 1


@pytest.mark.parametrize('argv', [['--rate', '1e-300'], ['--rate', 'nan'], ['--rate', '1e6'],
                                  ['--max-gap', '0'], ['--max-gap', 'inf']])
def test_play_refuses_a_bad_rate_or_gap_before_opening_anything(argv, capsys, tmp_path):
    from beam_observer.cli import main
    assert main(['play', str(tmp_path / 'no_such_bag')] + argv) == 2
    err = capsys.readouterr().err
    assert err.count('\n') == 1 and argv[0] in err and 'no such bag' not in err, err
