"""
Diagnostics without diagnostic_updater: status builders and a rate meter.

Each node publishes ``diagnostic_msgs/DiagnosticArray`` on ``/diagnostics``
about once per second, one ``DiagnosticStatus`` per concern (rate, inputs,
rejected messages, checks).
"""

import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

# Levels as ints (DiagnosticStatus stores them as one byte).
OK = DiagnosticStatus.OK[0]
WARN = DiagnosticStatus.WARN[0]
ERROR = DiagnosticStatus.ERROR[0]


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
        `OK`, `WARN` or `ERROR`.
    message : str
        One-line summary.
    values : dict, optional
        Key/value pairs (converted with ``str``).

    Returns
    -------
    DiagnosticStatus
        The status.

    """
    return DiagnosticStatus(
        level=bytes([level]), name=f'{node_name}: {name}', message=message,
        hardware_id='beam_observer',
        values=[KeyValue(key=str(k), value=str(v)) for k, v in (values or {}).items()])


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

    def tick(self):
        """Count one event."""
        self.count += 1
        self.total += 1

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
