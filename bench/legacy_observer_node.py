"""
The observer node's hot path as of commit 238f165, kept for before/after timing.

`bench_ros_hotpath` runs this node beside the current ``ObserverNode`` in
the same run (same source, same executor, same machine load).  The class
below overrides exactly the callbacks that the optimisation changed
(``on_outputs``, ``on_inputs``, ``on_timer``, ``_publish_estimate``,
``_now_ns``) with that commit's code, and the helpers it called
(``read_vector``, ``joint_state`` and ``to_array`` of
``beam_observer.ros.messages``) are copied here unchanged: a new JointState and
a new name list per message, two numpy reductions per validation, and the
clock read through ``Clock.now()``.  Its four publishers are recreated with
rclpy's default QoS event handlers, as they were then.  Everything else (the estimator, the
model observer, diagnostics) is shared with the current node.
"""

from array import array
import time

from beam_observer.core.estimator import SampleRejected
from beam_observer.ros.messages import ns_to_stamp, SampleError, stamp_to_ns
from beam_observer.ros.observer_node import ObserverNode
from beam_observer.ros.params import result_qos
from diagnostic_msgs.msg import DiagnosticArray
import numpy as np
from sensor_msgs.msg import JointState
from visualization_msgs.msg import Marker

MAX_ABS = 1e12


def to_array(values):
    """Convert a float vector to ``array('d')`` (commit 238f165)."""
    out = array('d')
    out.frombytes(np.ascontiguousarray(values, dtype=float).tobytes())
    return out


def read_vector(msg, field, names):
    """Extract and validate one float vector from a JointState (commit 238f165)."""
    if list(msg.name) != names:
        raise SampleError('wrong_names', f'expected {names}, got {list(msg.name)[:8]}')
    raw = getattr(msg, field)
    if len(raw) != len(names):
        raise SampleError('wrong_length', f'{field} has {len(raw)} values, expected {len(names)}')
    values = np.array(raw, dtype=float)
    if not np.all(np.isfinite(values)):
        raise SampleError('non_finite', f'{field} contains NaN or Inf')
    if np.any(np.abs(values) > MAX_ABS):
        raise SampleError('out_of_range', f'{field} has a value beyond +-{MAX_ABS:g}')
    return values


def joint_state(stamp_ns, names, position=None, velocity=None, effort=None, frame_id=''):
    """Build a new JointState per message (commit 238f165)."""
    msg = JointState()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = frame_id
    msg.name = list(names)
    if position is not None:
        msg.position = to_array(position)
    if velocity is not None:
        msg.velocity = to_array(velocity)
    if effort is not None:
        msg.effort = to_array(effort)
    return msg


class LegacyObserverNode(ObserverNode):
    """``ObserverNode`` with the callbacks and publishers of commit 238f165."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        # publishers with rclpy's default event handlers, as then
        for attr, msg_type, topic, qos in (
                ('pub_estimate', JointState, 'estimate', result_qos(self.settings)),
                ('pub_innovation', JointState, 'innovation', result_qos(self.settings)),
                ('pub_marker', Marker, 'deflection', 10),
                ('pub_diag', DiagnosticArray, '/diagnostics', 10)):
            self.destroy_publisher(getattr(self, attr))
            setattr(self, attr, self.create_publisher(msg_type, topic, qos))
        # typed subscriptions, as then (the node now takes its samples as bytes)
        for sub in list(self.subscriptions):
            name = sub.topic_name.rsplit('/', 1)[-1]
            if name in ('outputs', 'inputs') and getattr(sub, 'raw', False):
                qos = sub.qos_profile
                self.destroy_subscription(sub)
                self.create_subscription(JointState, name, getattr(self, f'on_{name}'), qos)

    def on_outputs(self, msg):
        """Validate and queue an output sample."""
        try:
            y = read_vector(msg, 'position', self.output_names)
            self.estimator.add_output(stamp_to_ns(msg.header.stamp), y, self._now_ns())
        except (SampleError, SampleRejected) as err:
            self._reject('outputs', err.reason, str(err))
            return
        self._last_arrival_wall = time.monotonic()

    def on_inputs(self, msg):
        """Validate and queue an input sample (zero-order hold from its stamp)."""
        try:
            u = read_vector(msg, 'effort', self.input_names)
            self.estimator.add_input(stamp_to_ns(msg.header.stamp), u, self._now_ns())
        except (SampleError, SampleRejected) as err:
            self._reject('inputs', err.reason, str(err))

    def _now_ns(self):
        return self.get_clock().now().nanoseconds

    def on_timer(self):
        """Fold in due samples, publish the estimate and the innovation."""
        now = self._now_ns()
        est = self.estimator
        # (the clock and staleness bookkeeping of that commit's node now lives in
        # the estimator; the same rules, called the same way per tick)
        last = getattr(self, '_legacy_last_now_ns', None)
        if last is not None and now < last:
            est.time_jumped_back(now)
        self._legacy_last_now_ns = now
        self.rate.tick()
        done = est.advance(now)
        st = self.settings
        stale, _ = est.update_stale(now, time.monotonic())
        if done:
            stamp, innovation = done[-1]
            self.pub_innovation.publish(joint_state(stamp, self.output_names, innovation))
            if st['observer.predict_to_current_time']:
                xi, eta = est.predict(now)
                self._publish_estimate(now, xi, eta, 'predicted')
            else:
                obs = est.observer
                self._publish_estimate(est.time_ns, obs.xi, obs.eta, 'corrected')
        elif (stale or est.waiting_for_inputs(now)) and est.time_ns is not None:
            if st['observer.stale_behavior'] == 'predict':
                xi, eta = est.predict(now)
                self._publish_estimate(now, xi, eta, 'open_loop')
            else:
                obs = est.observer
                self._publish_estimate(est.time_ns, obs.xi, obs.eta, 'held')

    def _publish_estimate(self, stamp_ns, xi, eta, status):
        self.pub_estimate.publish(joint_state(stamp_ns, self.mode_names, xi, eta,
                                              frame_id=status))
        rate = self.settings['marker.rate']
        if rate > 0 and stamp_ns >= self._next_marker_ns:
            self._next_marker_ns = stamp_ns + int(1_000_000_000 / rate)
            self.pub_marker.publish(self.marker.fill(self.get_clock().now().to_msg(), xi))
