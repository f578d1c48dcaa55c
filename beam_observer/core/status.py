"""
The status rules of the nodes' ``/diagnostics``, as functions of plain values.

Each rule returns a level (`OK`, `WARN`, `ERROR`, `STALE`: numerically
those of ``diagnostic_msgs/DiagnosticStatus``), a one-line message and,
where the node publishes them, the key-value pairs; the node only turns
them into messages (`beam_observer.ros.diagnostics`).  `observer_statuses`
is the observer node's whole report; `LogThrottle` the nodes' log policy
(one line per kind per period, the suppressed ones counted).
"""

import math
import time

from beam_observer.core.estimator import NS

# Status levels, numerically those of diagnostic_msgs/DiagnosticStatus.
OK, WARN, ERROR, STALE = 0, 1, 2, 3
# Seconds after a reset (the clock jumped back) that the ``inputs`` status stays WARN.
RECENT_RESET = 10.0
# A check level of `beam_observer.core.checks` to a status level.
CHECK_LEVELS = {'ok': OK, 'warn': WARN, 'error': ERROR}


class LogThrottle:
    """
    Allow one log line per `period` seconds and kind; count the suppressed ones.

    Parameters
    ----------
    period : float
        Seconds between two lines of the same kind.
    clock : callable
        Returns seconds (monotonic wall time by default).

    """

    def __init__(self, period=5.0, clock=time.monotonic):
        self.period, self.clock = period, clock
        self._last = {}
        self.suppressed = {}

    def __call__(self, kind):
        """
        Return None if a line of `kind` must be suppressed now, else the count suppressed since.

        The caller logs when the result is not None, mentioning the count if it
        is positive.
        """
        now = self.clock()
        last = self._last.get(kind)
        if last is not None and now - last < self.period:
            self.suppressed[kind] = self.suppressed.get(kind, 0) + 1
            return None
        self._last[kind] = now
        return self.suppressed.pop(kind, 0)


def rate_status(achieved, requested, ticks):
    """
    Level and message of an update rate measured over the last period.

    Parameters
    ----------
    achieved : float
        Updates per second of the node's clock (nan when the clock did not
        advance).
    requested : float
        The configured rate (Hz).
    ticks : int
        Updates counted in the period.

    Returns
    -------
    (int, str)
        STALE when nothing ran or the rate is unknown (a clock that stopped
        says nothing about the rate), WARN below 90 % of `requested`, else OK.

    """
    if ticks == 0:
        return STALE, ('no update in the last period: the clock did not advance (/clock '
                       'stopped?); nothing is published')
    if not math.isfinite(achieved):
        return STALE, f'rate not measured yet ({ticks} updates so far)'
    text = f'{achieved:.1f} Hz of {requested:g} Hz requested'
    return (WARN if achieved < 0.9 * requested else OK), text


def estimate_status(stale, action, publish_age, fresh_within):
    """
    Level and message of the estimate stream.

    Parameters
    ----------
    stale : bool
        No output sample has arrived for the sensor timeout (`StreamingEstimator.stale`).
    action : str
        What the node publishes while stale (``open-loop prediction`` or
        ``held estimate``).
    publish_age : float or None
        Wall seconds since the last estimate was published (None: never).
    fresh_within : float
        Wall seconds within which an estimate must have been published for
        the stream to count as live.

    Returns
    -------
    (int, str)
        WARN and what is really published when stale or when nothing has
        been published within `fresh_within` (a stopped clock stops the
        update timer: then nothing is published, whatever the stale
        behaviour says), else OK.

    """
    if publish_age is None or publish_age > fresh_within:
        since = 'yet' if publish_age is None else f'for {publish_age:.1f} s'
        why = ('stale: no output samples' if stale else 'no estimate due')
        return WARN, (f'{why}; nothing published {since} (no output sample folded in yet, '
                      'or the clock does not advance)')
    if stale:
        return WARN, f'stale: no output samples, publishing the {action}'
    return OK, 'outputs flowing'


def fault_status(nonfinite_resets, since_last, recent=10.0):
    """
    Level and message of the non-finite resets: ERROR within `recent` s of the last one.

    Parameters
    ----------
    nonfinite_resets : int
        `StreamingEstimator.nonfinite_resets`.
    since_last : float or None
        Seconds since the last reset (None: never).
    recent : float
        Seconds the ERROR is shown after a reset.

    """
    if not nonfinite_resets:
        return OK, 'estimate finite'
    text = (f'{nonfinite_resets} non-finite estimates reset to the initial guess, the last '
            f'{since_last:.1f} s ago')
    return (ERROR if since_last is not None and since_last < recent else WARN), text


def queue_status(lengths, dropped, limit, age_s):
    """Level and message of the sample queues: WARN once anything was dropped."""
    text = ', '.join(f'{k} {n}' for k, n in lengths.items()) + ' queued'
    if any(dropped.values()):
        return WARN, (text + '; dropped ' + ', '.join(f'{k} {n}' for k, n in dropped.items())
                      + f' (bounds: {limit} entries, {age_s:g} s)')
    return OK, text


def observer_statuses(est, settings, now_ns, wall_s, rate, ticks, stale, publish_age,
                      last_published, rejected, last_reject_reason, checks):
    """
    Return the observer node's statuses as ``(name, level, message, values)``.

    Parameters
    ----------
    est : beam_observer.core.estimator.StreamingEstimator
        The estimator (its counters and queues are read).
    settings : mapping
        ``observer.rate``, ``observer.method`` and ``observer.sensor_timeout``
        are read.
    now_ns : int
        The node clock (ns).
    wall_s : float
        Wall seconds (``time.monotonic``), the clock of the estimator's wall times.
    rate : (float, float)
        Updates per second over the last period, by the node clock and by wall time.
    ticks : int
        Updates counted in that period.
    stale : bool
        `StreamingEstimator.update_stale` now.
    publish_age : float or None
        Wall seconds since the last estimate was published (None: never).
    last_published : str or None
        The status of that estimate.
    rejected : dict
        ``(topic, reason) -> count`` of rejected messages.
    last_reject_reason : str
        What the last one was.
    checks : sequence
        The model checks (``name``, ``level``, ``message``; `beam_observer.core.checks`).

    Returns
    -------
    list of (str, int, str, dict)
        ``rate``, ``inputs``, ``estimate``, ``queues``, ``rejected``, ``checks``.

    """
    requested = settings['observer.rate']
    achieved, wall_rate = rate
    statuses = []
    level, message = rate_status(achieved, requested, ticks)
    statuses.append(('rate', level, message,
                     {'requested_hz': requested, 'achieved_hz': f'{achieved:.3f}',
                      'achieved_wall_hz': f'{wall_rate:.3f}', 'samples_processed': est.processed,
                      'pending': est.pending, 'method': settings['observer.method']}))
    level, message = inputs_status(est, stale, publish_age,
                                   max(1.0, 2 * settings['observer.sensor_timeout']), wall_s)
    statuses.append(('inputs', level, message,
                     {'estimate_time': f'{(est.time_ns or 0) / NS:.6f}',
                      'stale': stale, 'resets': est.reset_count,
                      'last_published': last_published or 'nothing',
                      'open_loop_inputs': est.open_loop_inputs}))
    since = (None if est.last_nonfinite_ns is None
             else (now_ns - est.last_nonfinite_ns) / NS)
    level, message = fault_status(est.nonfinite_resets, since)
    statuses.append(('estimate', level, message, {'nonfinite_resets': est.nonfinite_resets}))
    lengths = est.queue_lengths
    level, message = queue_status(lengths, est.dropped, est.queue_limit, est.queue_age_ns / NS)
    statuses.append(('queues', level, message,
                     {**{f'{k}_queued': n for k, n in lengths.items()},
                      **{f'{k}_dropped': n for k, n in est.dropped.items()}}))
    statuses.append(('rejected', *rejected_status(rejected, last_reject_reason, est)))
    statuses.append(('checks', *checks_status(checks)))
    return statuses


def inputs_status(est, stale, publish_age, fresh_within, wall_s, recent=RECENT_RESET):
    """
    Level and message of the sample streams: `estimate_status` and the clock-jump resets.

    WARN for `recent` wall seconds after a reset (``est.last_reset_wall``);
    the message counts the resets and names the last.
    """
    level, message = estimate_status(stale, est.stale_action(), publish_age, fresh_within)
    if est.reset_count:
        message += f'; {est.reset_count} resets, last: {est.last_reset}'
    if est.last_reset_wall is not None and wall_s - est.last_reset_wall < recent:
        level = max(level, WARN)
    return level, message


def rejected_status(rejected, last_reason, est):
    """
    Level, message and values of the messages not used: WARN once any was rejected or gapped.

    Parameters
    ----------
    rejected : dict
        ``(topic, reason) -> count``.
    last_reason : str
        The last rejection, echoed when there was any.
    est : beam_observer.core.estimator.StreamingEstimator
        Its skipped duplicates and input gaps are reported.

    """
    total = sum(rejected.values())
    values = {f'{t}.{r}': n for (t, r), n in sorted(rejected.items())}
    values['duplicates_skipped'] = est.skipped_duplicates
    values['input_gaps'] = est.input_gaps
    message = f'{total} messages rejected' + (f'; last: {last_reason}' if total else '')
    if est.input_gaps:
        message += (f'; {est.input_gaps} outputs used without inputs up to their stamp '
                    f'(waited observer.input_wait)')
    return (WARN if total or est.input_gaps else OK), message, values


def checks_status(checks):
    """Level (the worst check's), message and values of the model checks."""
    worst = max((c.level for c in checks), key=['ok', 'warn', 'error'].index)
    return (CHECK_LEVELS.get(worst, ERROR), '; '.join(f'{c.name}: {c.level}' for c in checks),
            {c.name: c.message for c in checks})
