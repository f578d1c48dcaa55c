"""
``monitor_node``: the squared estimation error ``||z - zbar||^2`` at matched stamps.

Subscribes ``true_state`` (from the plant) and ``estimate`` (from the
observer), pairs messages with equal stamps, and publishes
``error_norm_sq`` (std_msgs/Float64, ``||e||^2`` in the units of the modal
state squared, kg m^2/s^2) and ``error`` (sensor_msgs/JointState: ``Delta_j``
in ``position``, ``delta_j`` in ``velocity``, same stamp).  It logs
``||e||^2`` once per ``monitor.log_period`` and reports in ``/diagnostics``
how many orders of magnitude ``||e||^2`` has fallen since the first match.
"""

from collections import OrderedDict
import math

from beam_observer import diagnostics
from beam_observer.estimator import NS
from beam_observer.messages import JointStateWriter, read_vector, SampleError, stamp_to_ns
from beam_observer.params import (
    create_publisher, declare_settings, result_qos, sample_qos, set_parameters_callback)
from beam_observer.runner import run
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64

# Unmatched messages kept per side (about 2 s at 1 kHz).
KEEP = 2048


class MonitorNode(Node):
    """The monitor node (see the module docstring)."""

    def __init__(self, **kwargs):
        super().__init__('monitor_node', **kwargs)
        self.settings = declare_settings(self, 'monitor')
        self.n_modes = self.settings['modes']
        self.mode_names = [f'mode_{j + 1}' for j in range(self.n_modes)]
        self._error_msg = JointStateWriter(self.mode_names, ('position', 'velocity'))
        self.true = OrderedDict()
        self.estimates = OrderedDict()
        self.first = None
        self.first_stamp = None
        self.last = None
        self.last_stamp = None
        self.matches = 0
        self.rejected = {}
        self.last_true_stamp = None
        self.restarts = 0
        self._next_log_ns = None
        qos = sample_qos(self.settings)
        self.create_subscription(JointState, 'true_state', self.on_true, qos)
        self.create_subscription(JointState, 'estimate', self.on_estimate, qos)
        self.pub_norm = create_publisher(self, Float64, 'error_norm_sq', result_qos(self.settings))
        self.pub_error = create_publisher(self, JointState, 'error', result_qos(self.settings))
        self.pub_diag = create_publisher(self, DiagnosticArray, '/diagnostics', 10)
        self.diag_timer = self.create_timer(self.settings['diagnostics.period'],
                                            self.publish_diagnostics,
                                            clock=Clock(clock_type=ClockType.STEADY_TIME))
        set_parameters_callback(self, lambda: self.settings, self._apply)

    def _apply(self, new):
        if new['diagnostics.period'] != self.settings['diagnostics.period']:
            self.diag_timer.timer_period_ns = int(round(new['diagnostics.period'] * NS))
        self.settings = new

    def _read(self, msg, topic):
        try:
            xi = read_vector(msg, 'position', self.mode_names)
            eta = read_vector(msg, 'velocity', self.mode_names)
        except SampleError as err:
            self.rejected[(topic, err.reason)] = self.rejected.get((topic, err.reason), 0) + 1
            return None
        return stamp_to_ns(msg.header.stamp), xi, eta

    def on_true(self, msg):
        """Store the true state; match a waiting estimate."""
        got = self._read(msg, 'true_state')
        if got is None:
            return
        stamp, xi, eta = got
        if self.last_true_stamp is not None and stamp < self.last_true_stamp - NS:
            self._restart(stamp)
        self.last_true_stamp = stamp
        est = self.estimates.pop(stamp, None)
        if est is not None:
            self._match(stamp, (xi, eta), est)
        else:
            self._keep(self.true, stamp, (xi, eta))

    def on_estimate(self, msg):
        """Match the estimate with the true state of the same stamp."""
        got = self._read(msg, 'estimate')
        if got is None:
            return
        stamp, xi, eta = got
        true = self.true.pop(stamp, None)
        if true is not None:
            self._match(stamp, true, (xi, eta))
        else:
            self._keep(self.estimates, stamp, (xi, eta))

    def _restart(self, stamp):
        """True-state stamps went back (plant restarted): start matching afresh."""
        self.restarts += 1
        self.get_logger().warning(
            f'true_state stamps jumped back from {self.last_true_stamp / NS:.3f} s to '
            f'{stamp / NS:.3f} s (plant restarted?): matching restarts, orders fallen are '
            'counted from the next match')
        self.true.clear()
        self.estimates.clear()
        self.first = self.first_stamp = self.last = self.last_stamp = None
        self._next_log_ns = None

    @staticmethod
    def _keep(store, stamp, value):
        store[stamp] = value
        while len(store) > KEEP:
            store.popitem(last=False)

    def _match(self, stamp, true, est):
        delta = true[0] - est[0]
        small_delta = true[1] - est[1]
        e2 = float(delta @ delta + small_delta @ small_delta)
        self.matches += 1
        if self.first is None:
            self.first, self.first_stamp = e2, stamp
        self.last, self.last_stamp = e2, stamp
        self.pub_norm.publish(Float64(data=e2))
        self.pub_error.publish(self._error_msg.fill(stamp, delta, small_delta))
        period_ns = int(self.settings['monitor.log_period'] * NS)
        if self._next_log_ns is None or stamp >= self._next_log_ns:
            self._next_log_ns = stamp + period_ns
            self.get_logger().info(f't = {stamp / NS:9.3f} s  ||e||^2 = {e2:.3e}  '
                                   f'orders fallen {self.orders_fallen():5.1f}')

    def orders_fallen(self):
        """Return ``log10(||e(first)||^2 / ||e(last)||^2)`` (nan before two matches)."""
        if self.first is None or self.last is None or self.last <= 0 or self.first <= 0:
            return math.nan if self.first is None else math.inf
        return math.log10(self.first / self.last)

    def publish_diagnostics(self):
        """Publish the error and how far it has fallen."""
        name = self.get_fully_qualified_name()
        total = sum(self.rejected.values())
        values = {'matches': self.matches, 'error_norm_sq': self.last,
                  'first_error_norm_sq': self.first,
                  'orders_fallen': f'{self.orders_fallen():.2f}',
                  'last_stamp': f'{(self.last_stamp or 0) / NS:.6f}',
                  'unmatched_true': len(self.true), 'unmatched_estimates': len(self.estimates),
                  'plant_restarts': self.restarts}
        values.update({f'rejected.{t}.{r}': n for (t, r), n in self.rejected.items()})
        matched = self.last is not None
        level = diagnostics.OK if matched and not total else diagnostics.WARN
        message = (f'||e||^2 = {self.last:.3e}, {self.orders_fallen():.1f} orders of magnitude '
                   'below the first match' if matched else 'no matched stamps yet')
        if total:
            message += f'; {total} messages rejected'
        statuses = [diagnostics.status(name, 'error', level, message, values)]
        self.pub_diag.publish(diagnostics.array(self.get_clock().now().to_msg(), statuses))


def main(args=None):
    """Run ``monitor_node`` (``ros2 run beam_observer monitor_node``)."""
    return run(MonitorNode, 'monitor_node', args)


if __name__ == '__main__':
    raise SystemExit(main())
