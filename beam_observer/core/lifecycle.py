"""
What a managed node does in each lifecycle state, and what ``/diagnostics`` says.

The ROS side (`beam_observer.ros.managed`) drives the transitions of
``rclpy.lifecycle``; the rules are here, as plain values:

- ``unconfigured``: nothing built (only ``autostart`` declared).
- ``inactive``: parameters declared and checked, model and checks built;
  no sample is used (every one that arrives is dropped) and nothing is
  published but the transition's own ``/diagnostics`` status.
- ``active``: samples used, timers running, results published.
- ``finalized``: shut down.

A failed transition is reported with its reason (level ERROR) until the
next one succeeds.
"""

from beam_observer.core.status import ERROR, OK, WARN

STATES = ('unconfigured', 'inactive', 'active', 'finalized')

_MESSAGES = {
    'unconfigured': (WARN, 'unconfigured: nothing built; configure to start'),
    'inactive': (WARN, 'inactive: parameters, model and checks built; samples dropped, '
                 'nothing published; activate to start'),
    'active': (OK, 'active: taking samples and publishing'),
    'finalized': (WARN, 'finalized: shut down'),
}


def takes_samples(state: str) -> bool:
    """Return True if a node in `state` uses the samples it receives (and runs its timers)."""
    return state == 'active'


def lifecycle_status(state: str, failure: str = '') -> tuple:
    """
    Return ``(level, message)`` of the ``lifecycle`` status of a node in `state`.

    Parameters
    ----------
    state : str
        One of `STATES`.
    failure : str
        The reason the last transition failed ('' if it succeeded).

    Returns
    -------
    tuple
        ``(level, message)``; level ERROR with the reason after a failure.

    """
    if state not in _MESSAGES:
        raise ValueError(f'lifecycle state {state!r} is not one of {", ".join(STATES)}')
    level, message = _MESSAGES[state]
    if failure:
        return ERROR, f'{state} after a failed transition: {failure}'
    return level, message
