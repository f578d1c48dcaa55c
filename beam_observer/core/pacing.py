"""
When the observer's fixed-rate update runs, and what the ``rate`` status counts.

With ``observer.publish: sample`` each sample that arrives in order is folded
in and published by `StreamingEstimator.take_arrivals`, so while samples flow
the fixed-rate update (`StreamingEstimator.tick`) has nothing to do: the
timer then runs as a watchdog (`tick_period_ns`), and the ``rate`` status
counts the samples, not the watchdog's ticks (`updates`).  ROS-free; the node
(`beam_observer.ros.observer_node`) applies both.
"""

from beam_observer.core.units import NS

# The watchdog's period: sensor_timeout / WATCHDOG_DIVISOR, at most WATCHDOG_MAX s
# and never faster than observer.rate, so that staleness is still noticed within
# a tenth of the timeout after it.
WATCHDOG_DIVISOR = 10
WATCHDOG_MAX = 0.1


def tick_period_ns(est, period_ns, now_ns):
    """
    Return the period (ns) the fixed-rate update of `est` should run at now.

    ``publish: timer``: always `period_ns` (``1 / observer.rate``).
    ``publish: sample``: `period_ns` before the first sample, while stale
    (`StreamingEstimator.update_stale`: until a tick has seen the outputs
    flowing again), while the next output queued follows a gap (it waits for
    the reorder window, and only `tick` folds it in) and while one has waited
    in the queue for more than half of `period_ns` (for its inputs, or for
    the clock to reach its stamp); otherwise the watchdog period,
    ``sensor_timeout / WATCHDOG_DIVISOR`` capped at `WATCHDOG_MAX` s and never
    shorter than `period_ns`: samples that flow in order need no tick.

    Parameters
    ----------
    est : beam_observer.core.estimator.StreamingEstimator
        The estimator.
    period_ns : int
        The nominal period, ``1 / observer.rate`` in ns.
    now_ns : int
        Current clock time (ns).

    Returns
    -------
    int

    """
    if est.publish != 'sample' or est.time_ns is None or est.stale_since is not None:
        return period_ns
    head = est.next_output
    if head is not None:
        stamp, arrived = head
        last, spacing = est.last_output_ns, est.spacing_ns    # (as `take_arrivals`)
        if now_ns - arrived > period_ns // 2 \
                or (spacing and last is not None and stamp - last > 3 * spacing // 2):
            return period_ns
    watchdog = min(est.sensor_timeout_ns // WATCHDOG_DIVISOR, int(WATCHDOG_MAX * NS))
    return max(period_ns, watchdog)


def updates(est, tick, timer):
    """
    Return how many updates `tick` counts for the ``rate`` status.

    ``publish: timer``: one per tick of the timer, whatever it did (the
    paper's fixed rate); arrivals count none.  ``publish: sample``: the
    samples folded in, on arrival or by a tick; a tick that folded none
    counts one if it published (``open_loop``, ``held``: stale) or while no
    sample has been folded in (before the first, after a reset), so that the
    status reads the sample rate while samples flow, the tick rate
    otherwise, and never the watchdog's ticks (`tick_period_ns`).

    Parameters
    ----------
    est : beam_observer.core.estimator.StreamingEstimator
        The estimator.
    tick : beam_observer.core.estimator.Tick or None
        What `StreamingEstimator.tick` (`timer` true) or
        `StreamingEstimator.take_arrivals` returned.
    timer : bool
        Whether it came from the timer.

    Returns
    -------
    int

    """
    if est.publish != 'sample':
        return 1 if timer else 0
    if tick is None:
        return 0
    if tick.innovations:
        return len(tick.innovations)
    return 1 if timer and (tick.estimate is not None or est.time_ns is None) else 0
