"""
Pairing two streams of stamped messages, and keeping each stream to one publisher.

What the monitor node (`beam_observer.ros.monitor_node`) matches
``true_state`` and ``estimate`` with; no ROS here (a subscription is
anything with ``get_publisher_count()``, message info a dict).

Matching
    Each side waits in a `MatchingBuffer` for its partner, bounded by count
    (`KEEP` messages) and by stamps (`KEEP_TIME` seconds behind the newest
    on that side).  A match discards the older entries of both sides (the
    plant and the observer publish in stamp order, so they can never match:
    counted as ``skipped``); a message older than the other side's newest
    stamp with no partner can never match either (counted as ``late``, not
    kept).  What the bounds evict is counted as ``dropped`` with a WARN at
    most once per 5 s.  The ``buffers`` status reports each buffer's length.

One source per topic
    Two observers in one namespace publish on one ``estimate`` topic; their
    estimates must not be mixed into one error.  rclpy 7.1's message info
    has no publisher GID, but every publisher numbers its messages
    (``publication_sequence_number``).  While more than one publisher is
    matched, a publisher joining or a jump in the numbers (back, or forward
    by more than `MAX_GAP`) starts a hold of `HOLD` seconds in which the
    topic's messages are not used, and two jumps within one hold show two
    interleaved streams.  Matching then pauses (the topic's messages are
    dropped and counted, the buffers cleared, one ERROR logged) and the
    ``publishers`` status is ERROR, naming the publishers with their GIDs.
    It resumes when one publisher is left and `CLEAN_RUN` messages in a row
    show no jump (what the other sent may still be queued), or when one
    stream has run alone for `QUIET` seconds while the others stay matched
    but silent (a killed observer stays matched until its DDS lease runs
    out); orders fallen are then counted from the next match.  One jump (an
    observer restarted while the dead one is still matched) only costs the
    messages of one hold.  Not caught: a second stream whose numbers run
    less than `MAX_GAP` ahead of the first lets its first message through
    before the jump back is seen.  The same guard protects ``true_state``.
"""

from collections import OrderedDict
import math
import time

from beam_observer.core.estimator import NS
from beam_observer.core.status import ERROR, OK, STALE, WARN

# Unmatched messages kept per side: at most KEEP (about 2 s at 1 kHz), and
# none more than KEEP_TIME seconds of stamps behind the newest on that side.
KEEP = 2048
KEEP_TIME = 2.0
# Seconds (wall) that a topic is held after a publisher joined or its
# sequence numbers jumped while several publishers are matched.
HOLD = 0.5
# A sequence number this far ahead of the last one (a burst of losses is
# shorter) counts as a jump to another stream, like one that goes back.
MAX_GAP = 100
# After mixing, matching resumes once one publisher is left and this many
# messages in a row have run without a jump.
CLEAN_RUN = 20
# ... or, with several publishers still matched, once no jump has been seen
# for this long (s, wall) and the last CLEAN_RUN messages ran clean.
QUIET = 2.0
_SEQUENCE_UNSUPPORTED = 2 ** 63     # rmw reports an unsupported number as UINT64_MAX


class MatchingBuffer:
    """
    Messages of one side waiting for the other side's message of the same stamp.

    Parameters
    ----------
    topic : str
        ``true_state`` or ``estimate`` (for reports).
    keep : int
        Most messages kept.
    keep_ns : int
        Most nanoseconds of stamps kept behind the newest stamp received.
    clock : callable
        Wall seconds (``time.monotonic`` by default), for `received_wall`.

    Attributes
    ----------
    newest : int or None
        Newest stamp received on this side (ns).
    dropped : int
        Messages evicted by the bounds.
    skipped : int
        Messages discarded because a later stamp matched (they cannot match).
    late : int
        Messages that arrived after the other side had passed their stamp.
    received_wall : float or None
        `clock` at the last message received.
    received_node : int or None
        The node clock (ns) at the last message received.

    """

    def __init__(self, topic, keep=KEEP, keep_ns=int(KEEP_TIME * NS), clock=time.monotonic):
        self.topic = topic
        self.clock = clock
        self.keep = keep
        self.keep_ns = keep_ns
        self.store = OrderedDict()
        self.newest = None
        self.dropped = self.skipped = self.late = 0
        self.received_wall = None
        self.received_node = None

    def __len__(self):
        return len(self.store)

    def clear(self):
        """Forget every kept message and the newest stamp (counters stay)."""
        self.store.clear()
        self.newest = None

    def receive(self, stamp, now_ns):
        """Note a message stamped `stamp` (ns) as received at node time `now_ns`."""
        self.received_wall = self.clock()
        self.received_node = now_ns
        if self.newest is None or stamp > self.newest:
            self.newest = stamp

    def put(self, stamp, value):
        """Keep `value` under `stamp`; evict beyond the bounds; return how many were evicted."""
        self.store[stamp] = value
        evicted = 0
        horizon = (self.newest if self.newest is not None else stamp) - self.keep_ns
        while self.store and (len(self.store) > self.keep
                              or next(iter(self.store)) < horizon):
            self.store.popitem(last=False)
            evicted += 1
        self.dropped += evicted
        return evicted

    def skip_older(self, stamp):
        """Discard every kept message stamped before `stamp`."""
        while self.store and next(iter(self.store)) < stamp:
            self.store.popitem(last=False)
            self.skipped += 1

    def span(self):
        """Seconds of stamps the buffer holds when full (the smaller bound, at the seen rate)."""
        if len(self.store) < 2:
            return self.keep_ns / NS
        stamps = list(self.store)
        per = (stamps[-1] - stamps[0]) / (len(stamps) - 1)
        return min(self.keep_ns, per * self.keep) / NS if per > 0 else self.keep_ns / NS


class SingleSource:
    """
    Admit the messages of one topic only while they come from one publisher.

    Parameters
    ----------
    topic : str
        The topic, for reports.
    subscription : object
        Its subscription (``get_publisher_count()`` is asked at every
        message; an rclpy ``Subscription`` in the node).
    hold : float
        Wall seconds a topic is held after a publisher joined or its
        sequence numbers jumped while several publishers were matched.
    clock : callable
        Wall seconds (``time.monotonic`` by default): holds and quiet times.
    system_ns : callable
        The system clock in ns (``time.time_ns`` by default), the clock of
        the messages' source timestamps.

    Attributes
    ----------
    mixed : bool
        Two interleaved streams were seen: everything is dropped until at
        most one publisher is matched, or one stream has run alone for
        `QUIET` seconds.
    resuming : bool
        One publisher is left after mixing: messages are dropped until
        `CLEAN_RUN` in a row have consecutive numbers (the subscription's
        queue may still hold the other publisher's), and no message whose
        source timestamp is older than the last moment several publishers
        were seen is admitted (a block of the other's queued messages would
        otherwise pass as a clean run: seen under load).
    held : int
        Messages dropped (held, mixed or resuming).
    received : int
        Messages offered to `admit`.
    episodes : int
        How many times mixing was detected.
    publishers : int
        Publishers matched at the last message.

    """

    def __init__(self, topic, subscription, hold=HOLD, clock=time.monotonic,
                 system_ns=time.time_ns):
        self.topic = topic
        self.clock, self.system_ns = clock, system_ns
        self.subscription = subscription
        self.hold = hold
        self.last_sequence = self.hold_until = None
        self._jumps_in_hold = self._clean = 0
        self._last_jump = -math.inf
        # after mixing: messages published (source timestamp, system clock) before
        # the last moment several publishers were seen may still be queued from
        # the one that left; they are not admitted
        self._resume_after_ns = self._several_seen_ns = None
        self.mixed = self.resuming = False
        self.held = self.received = self.episodes = self.publishers = 0

    def admit(self, info):
        """
        Decide whether a message with message info `info` may be used.

        Parameters
        ----------
        info : dict or None
            The message info rclpy passes to a two-argument callback
            (``publication_sequence_number``, ``source_timestamp``).

        Returns
        -------
        bool
            True to use the message.

        """
        count = self.subscription.get_publisher_count()
        joined, self.publishers = count > self.publishers, count
        sequence = (info or {}).get('publication_sequence_number')
        if sequence is not None and sequence >= _SEQUENCE_UNSUPPORTED:
            sequence = None
        # a number going back, or forward by more than MAX_GAP: another stream
        jump = (sequence is not None and self.last_sequence is not None
                and not 0 < sequence - self.last_sequence <= MAX_GAP)
        self.received += 1
        self._clean = 0 if jump else self._clean + 1
        if sequence is not None:
            self.last_sequence = sequence
        wall = self.clock()
        if jump:
            self._last_jump = wall
        if count <= 1:
            if self.mixed:      # the queue may still hold the other's messages
                self.mixed, self.resuming = False, True
                self._resume_after_ns = self._several_seen_ns
            self.hold_until = None
            source_ns = (info or {}).get('source_timestamp')
            if (self._resume_after_ns is not None and source_ns
                    and source_ns < self._resume_after_ns):
                self.held += 1      # published while both streams ran: never matched
                self._clean = 0
                return False
            if self.resuming and self._clean < CLEAN_RUN:
                self.held += 1
                return False
            self.resuming = False
            return True
        self._several_seen_ns = self.system_ns()
        if joined or (jump and not self._holding(wall)):
            self.hold_until, self._jumps_in_hold = wall + self.hold, 0
        if jump:
            self._jumps_in_hold += 1
        # two jumps within one hold: two interleaved streams (one jump is a
        # restart); without numbers the streams cannot be told apart at all
        if sequence is None or (jump and self._jumps_in_hold >= 2):
            if not self.mixed:
                self.episodes += 1
            self.mixed = True
        elif self.mixed and self._clean >= CLEAN_RUN and wall - self._last_jump >= QUIET:
            self.mixed = False      # one stream again: the others are matched but silent
        if self.mixed or self._holding(wall):
            self.held += 1
            return False
        return True

    def _holding(self, wall):
        return self.hold_until is not None and wall < self.hold_until


def arrive(mine, other, stamp, value, now_ns):
    """
    File a message stamped `stamp` on side `mine` and look for its partner on `other`.

    Parameters
    ----------
    mine, other : MatchingBuffer
        The message's side and the other side.
    stamp : int
        Its stamp (ns).
    value : object
        What is kept until its partner comes.
    now_ns : int
        The node clock (ns).

    Returns
    -------
    (str, object)
        ``('match', partner)``: the other side's value of the same stamp
        (the older entries of both sides are discarded as ``skipped``);
        ``('late', None)``: the other side passed `stamp`, it cannot match;
        ``('kept', evicted)``: kept, with how many the bounds evicted.

    """
    mine.receive(stamp, now_ns)
    partner = other.store.pop(stamp, None)
    if partner is not None:
        mine.skip_older(stamp)
        other.skip_older(stamp)
        return 'match', partner
    if other.newest is not None and stamp <= other.newest:
        mine.late += 1             # its partner is gone or never came: it cannot match
        return 'late', None
    return 'kept', mine.put(stamp, value)


def why_stale(sources, buffers, started_wall, wall, now_ns, stale_after):
    """
    Say why nothing has matched lately (the message of a STALE ``error`` status).

    Parameters
    ----------
    sources : dict
        Topic -> `SingleSource`.
    buffers : (MatchingBuffer, MatchingBuffer)
        ``true_state`` and ``estimate``.
    started_wall : float
        Wall seconds at the start (what "nothing received" counts from).
    wall : float
        Wall seconds now (the clock of the buffers' ``received_wall``).
    now_ns : int
        The node clock (ns).
    stale_after : float
        Seconds without a message after which a side counts as silent.

    """
    for topic, source in sources.items():
        if source.mixed:
            return (f'matching paused: {source.publishers} publishers send interleaved '
                    f'messages on {topic}')
    for buf in buffers:
        since = wall - (buf.received_wall or started_wall)
        if buf.received_node is not None:
            since = max(since, (now_ns - buf.received_node) / NS)
        if since > stale_after:
            seen = 'nothing received' if buf.received_wall is None else (
                f'nothing received for {since:.1f} s')
            return f'no usable {buf.topic}: {seen}'
    true, estimates = buffers
    if true.newest is None or estimates.newest is None:
        return 'waiting for both true_state and estimate'
    lag = (true.newest - estimates.newest) / NS
    for behind, ahead, gap in ((estimates, true, lag), (true, estimates, -lag)):
        if gap > 0 and (gap > ahead.span() or behind.late):
            return (f'{behind.topic} lags {ahead.topic} by {gap:.3f} s, more than the '
                    f'{ahead.topic} buffer keeps ({ahead.span():.3f} s, at most '
                    f'{ahead.keep} messages): it can never match ({behind.late} '
                    f'{behind.topic} messages too late)')
    return 'true_state and estimate arrive but their stamps never coincide'


def buffers_status(buffers, reported_drops):
    """
    Level, message and values of the matching buffers: WARN when some were dropped since.

    Parameters
    ----------
    buffers : sequence of MatchingBuffer
        The buffers reported on.
    reported_drops : int
        Messages dropped at the last report.

    Returns
    -------
    (int, str, dict, int)
        Level (`OK`, `WARN`), message, values, and the drops to pass as
        `reported_drops` next time.

    """
    values = {}
    for b in buffers:
        values.update({f'{b.topic}.length': len(b), f'{b.topic}.dropped': b.dropped,
                       f'{b.topic}.skipped': b.skipped, f'{b.topic}.late': b.late})
    values.update({'keep': KEEP, 'keep_time_s': KEEP_TIME})
    dropped = sum(b.dropped for b in buffers)
    new = dropped - reported_drops
    message = (', '.join(f'{b.topic} {len(b)} kept' for b in buffers)
               + f' (at most {KEEP} and {KEEP_TIME:g} s each)')
    if new:
        message += f'; {new} unmatched messages dropped since the last report'
    return (WARN if new else OK), message, values, dropped


def publishers_status(sources, names_of):
    """
    Level, message and values of the publishers per topic.

    WARN with several publishers on a topic, ERROR once their messages
    interleave (matching paused).

    Parameters
    ----------
    sources : dict
        Topic -> `SingleSource`.
    names_of : callable
        Topic -> the publishers' names (asked only with several publishers).

    """
    level, parts, values = OK, [], {}
    for topic, source in sources.items():
        count = source.subscription.get_publisher_count()
        values.update({f'{topic}.publishers': count, f'{topic}.held': source.held,
                       f'{topic}.mixing_detected': source.episodes})
        if count > 1:
            names = names_of(topic)
            values[f'{topic}.names'] = names
            if source.mixed:
                level = ERROR
                parts.append(f'{count} publishers send interleaved messages on {topic}, '
                             f'matching paused: {names}')
            else:
                level = max(level, WARN)
                parts.append(f'{count} publishers on {topic} (one stream so far): {names}')
    return level, '; '.join(parts) or 'one publisher (or none) per topic', values


def orders_fallen(first, last):
    """Return ``log10(first / last)`` of two ``||e||^2`` (nan before the first, inf at 0)."""
    if first is None or last is None or last <= 0 or first <= 0:
        return math.nan if first is None else math.inf
    return math.log10(first / last)


def share_beyond_n(state, last):
    """Return the share of ``state_error_sq`` `state` beyond mode ``N`` (`last` is ``||e||^2``)."""
    if state is None or last is None:
        return math.nan
    if state <= 0:
        return 0.0
    return max(0.0, state - last) / state


def error_status(fresh, last, first_fallen, share, state, deflection, n_modes, ages,
                 why, rejected, last_reject):
    """
    Level and message of the monitor's ``error`` status.

    Parameters
    ----------
    fresh : bool
        A match happened lately (in node and in wall time).
    last : float or None
        The last ``||e||^2`` (None: no match yet).
    first_fallen : float
        `orders_fallen` since the first match.
    share : float
        `share_beyond_n`.
    state, deflection : float or None
        The last ``state_error_sq`` and ``deflection_error`` (m).
    n_modes : int
        The observer's N.
    ages : (float, float)
        Seconds since the last match, node clock and wall.
    why : callable
        Returns why nothing matched (`why_stale`; called only when stale).
    rejected : int
        Messages rejected so far.
    last_reject : str
        The last rejection.

    Returns
    -------
    (int, str)
        OK while fresh (WARN once messages were rejected), else STALE with
        the reason.

    """
    if fresh:
        level = WARN if rejected else OK
        message = (f'||e||^2 = {last:.3e}, {first_fallen:.1f} orders of '
                   f'magnitude below the first match; state_error_sq = '
                   f'{state:.3e} ({100 * share:.3g} % beyond mode '
                   f'{n_modes}), deflection_error = {deflection:.3e} m')
    else:
        node_age, wall_age = ages
        level = STALE
        message = ('stale: ' + ('no matched stamps yet' if last is None else
                                f'no match for {node_age:.1f} s (node clock), '
                                f'{wall_age:.1f} s (wall); last ||e||^2 = {last:.3e}')
                   + '; ' + why())
    if rejected:
        message += f'; {rejected} messages rejected, last: {last_reject}'
    return level, message
