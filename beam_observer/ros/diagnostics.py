"""
Diagnostics without diagnostic_updater: status builders and a rate meter.

Each node publishes ``diagnostic_msgs/DiagnosticArray`` on ``/diagnostics``
about once per second, one ``DiagnosticStatus`` per concern (rate, inputs,
rejected messages, checks).

Every status is built by `status`, which cuts its name and message to
`MAX_MESSAGE` characters, every key and value to `MAX_VALUE`, and keeps at
most `MAX_VALUES` key/value pairs: whatever a node puts in a status (an
echo of a rejected message included), no ``/diagnostics`` message can be
huge.
"""

import time

from beam_observer.core import status as core_status
from beam_observer.ros.messages import cut
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

# Levels as ints (DiagnosticStatus stores them as one byte).  STALE: the
# quantity the status is about is not fresh (diagnostic_msgs level 3).
OK = DiagnosticStatus.OK[0]
WARN = DiagnosticStatus.WARN[0]
ERROR = DiagnosticStatus.ERROR[0]
STALE = DiagnosticStatus.STALE[0]
# The core's status levels (`beam_observer.core.status`) to these.
LEVELS = {core_status.OK: OK, core_status.WARN: WARN, core_status.ERROR: ERROR,
          core_status.STALE: STALE}

# Longest status name and message, key and value (characters), and most
# key/value pairs in one status.
MAX_MESSAGE = 400
MAX_VALUE = 200
MAX_VALUES = 64


def status(node_name, name, level, message, values=None):
    """
    Build one DiagnosticStatus named ``<node>: <name>``.

    Parameters
    ----------
    node_name : str
        Fully qualified node name.
    name : str
        The concern, e.g. ``rate``.
    level : int
        `OK`, `WARN`, `ERROR` or `STALE`.
    message : str
        One-line summary, cut to `MAX_MESSAGE` characters.
    values : dict, optional
        Key/value pairs (converted with ``str``, each cut to `MAX_VALUE`
        characters); beyond `MAX_VALUES` pairs the rest are left out and a
        last pair ``values_left_out`` says how many.

    Returns
    -------
    DiagnosticStatus
        The status.

    """
    items = list((values or {}).items())
    pairs = [KeyValue(key=cut(k, MAX_VALUE), value=cut(v, MAX_VALUE))
             for k, v in items[:MAX_VALUES]]
    if len(items) > MAX_VALUES:
        pairs[-1] = KeyValue(key='values_left_out', value=str(len(items) - MAX_VALUES + 1))
    return DiagnosticStatus(
        level=bytes([level]), name=cut(f'{node_name}: {name}', MAX_MESSAGE),
        message=cut(message, MAX_MESSAGE), hardware_id='beam_observer', values=pairs)


def array(stamp, statuses):
    """Wrap statuses in a DiagnosticArray stamped `stamp`."""
    msg = DiagnosticArray()
    msg.header.stamp = stamp
    msg.status = list(statuses)
    return msg


class RateMeter:
    """
    Count events and report the achieved rate over the last report period.

    Rates are measured in the node's clock (simulated time under
    ``use_sim_time``) and in wall time.
    """

    def __init__(self):
        self.count = 0
        self.total = 0
        self._t0 = None
        self._wall0 = time.monotonic()

    def tick(self, n=1):
        """Count `n` events (one by default)."""
        self.count += n
        self.total += n

    def take(self, now_s):
        """Return ``(rate in node time, rate in wall time)`` since the last call; reset."""
        wall = time.monotonic()
        if self._t0 is None:
            self._t0, self._wall0, self.count = now_s, wall, 0
            return float('nan'), float('nan')
        dt, dw = now_s - self._t0, wall - self._wall0
        rate = self.count / dt if dt > 0 else float('nan')
        wall_rate = self.count / dw if dw > 0 else float('nan')
        self._t0, self._wall0, self.count = now_s, wall, 0
        return rate, wall_rate
