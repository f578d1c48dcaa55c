"""
When ``play`` publishes each message and what ``/clock`` says meanwhile, without ROS.

`Pacer.run` takes the bag's messages in log-time order and calls the
publishers of `beam_observer.ros.record_play.play` at their times: wall
time and bag time in integer nanoseconds throughout (a rate is a fraction
of integers, `check_rate`), so ``/clock`` is exact:

- before each message, ``/clock`` reads the message's log time exactly
  (once per distinct time: a bag has many messages per log time);
- in between, every ``1/clock_hz`` s, the bag time that has elapsed,
  rounded down and never past the next message's time;
- it never goes back (each value is above the last published one).

A jump of more than `max_gap` seconds of bag time between two messages is
reported and skipped (the next message is played at once, the clock steps
forward to it), so no message time makes ``play`` sleep for longer than
``max_gap / rate``; with ``/clock``, messages whose time a
``builtin_interfaces/Time`` cannot carry (beyond 2^31 s) are skipped and
counted.  docs/recorded.md, "Play".
"""

from dataclasses import dataclass
from fractions import Fraction
import math
import time

from beam_observer.recorded.codec import NS
from beam_observer.recorded.errors import BagError, one_line

RATE_RANGE = (1e-3, 1e3)     # play --rate
MAX_GAP = 60.0               # s of bag time: a longer jump between two messages is skipped
CLOCK_MAX_NS = (2**31 - 1) * NS + NS - 1      # builtin_interfaces/Time.sec is an int32


def check_rate(rate):
    """
    Return `rate` as a `~fractions.Fraction` (denominator at most 10^6), or raise `BagError`.

    A speed factor from ``RATE_RANGE[0]`` to ``RATE_RANGE[1]``.
    """
    lo, hi = RATE_RANGE
    if isinstance(rate, bool) or not isinstance(rate, (int, float)) \
            or not math.isfinite(rate) or not lo <= rate <= hi:
        raise BagError(f'--rate {one_line(rate, 40)}: expected a speed factor from {lo:g} '
                       f'to {hi:g}')
    return Fraction(rate).limit_denominator(10**6)


def check_max_gap(max_gap):
    """Return `max_gap` (s of bag time, > 0, finite) or raise `BagError`."""
    if isinstance(max_gap, bool) or not isinstance(max_gap, (int, float)) \
            or not (math.isfinite(max_gap) and 0 < max_gap <= 10**6):
        raise BagError(f'--max-gap {one_line(max_gap, 40)}: expected seconds from 0 to 1e6')
    return max_gap


@dataclass
class PlayCounts:
    """What `Pacer.run` did."""

    sent: int = 0
    jumps: int = 0          # jumps beyond max_gap, skipped
    unclockable: int = 0    # messages /clock could not carry, skipped


class Pacer:
    """
    Publish messages at their bag times scaled by a rate, and ``/clock`` between them.

    Parameters
    ----------
    rate : float
        Speed factor (`check_rate`).
    max_gap : float
        Seconds of bag time: a longer jump between two messages is skipped.
    clock_hz : float
        Rate of the ``/clock`` messages between two message times.
    now_ns, sleep : callable
        The wall clock (``time.monotonic_ns``) and ``time.sleep`` (seconds);
        injected by the tests.
    log : callable
        Takes a line per skipped jump and the count of unclockable messages.

    """

    def __init__(self, rate=1.0, max_gap=MAX_GAP, clock_hz=40.0, now_ns=time.monotonic_ns,
                 sleep=time.sleep, log=print):
        speed = check_rate(rate)
        self.num, self.den = speed.numerator, speed.denominator
        self.max_gap = check_max_gap(max_gap)
        self.gap_ns = int(max_gap * NS)
        self.period_ns = max(1, int(NS / clock_hz))
        self.now_ns, self.sleep, self.log = now_ns, sleep, log

    def run(self, messages, publish, publish_clock=None):
        """
        Play `messages`, ``(log_time_ns, item)`` in log-time order; return `PlayCounts`.

        ``publish(item)`` at each message's time; ``publish_clock(t_ns)``
        (an int), if given, as the module docstring says.
        """
        counts = PlayCounts()
        num, den = self.num, self.den
        bag0 = wall0 = last = None       # the anchor (bag ns, wall ns); the latest bag time
        last_clock = -1
        next_clock = 0
        for t_ns, item in messages:
            if publish_clock is not None and not 0 <= t_ns <= CLOCK_MAX_NS:
                counts.unclockable += 1
                continue
            if bag0 is None or t_ns - last > self.gap_ns:
                if bag0 is not None:
                    counts.jumps += 1
                    self.log(f'bag time jumps {(t_ns - last) / NS:.6g} s after message '
                             f'{counts.sent} (more than {self.max_gap:g} s): skipped, '
                             'playing on')
                bag0, wall0 = t_ns, self.now_ns()
            last = t_ns if last is None else max(last, t_ns)
            due = wall0 + -(-(t_ns - bag0) * den // num)        # ceil: never early
            while True:
                now = self.now_ns()
                if publish_clock is not None and now >= next_clock:
                    # floor, and never past this message: below t_ns only while early
                    bag_now = min(bag0 + (min(now, due) - wall0) * num // den, t_ns)
                    if bag_now > last_clock:
                        publish_clock(bag_now)
                        last_clock = bag_now
                    next_clock = now + self.period_ns
                if now >= due:
                    break
                wait = due - now if publish_clock is None else min(due - now, self.period_ns)
                self.sleep(wait / NS)
            if publish_clock is not None and t_ns > last_clock:
                publish_clock(t_ns)
                last_clock = t_ns
            publish(item)
            counts.sent += 1
        if counts.unclockable:
            self.log(f'{counts.unclockable} messages skipped: their time is outside what '
                     '/clock can carry (0 to 2^31 s)')
        return counts
