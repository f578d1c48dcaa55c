"""
``observer_node``: the Luenberger observer as a ROS 2 node.

Subscribes ``outputs`` and ``inputs`` (sensor_msgs/JointState), folds the
samples into the model observer in stamp order at ``observer.rate``, and
publishes ``estimate`` (xibar in ``position``, etabar in ``velocity``),
``innovation`` (``y - C1 xibar`` before each correction), ``deflection``
(visualization_msgs/Marker) and ``/diagnostics``.  All mathematics is in
`beam_observer.core`; stamp handling in `beam_observer.core.estimator`.

``estimate`` carries its status in ``header.frame_id``: ``corrected`` (the
estimate at the stamp of the last sample folded in), ``predicted`` (with
``observer.predict_to_current_time``: propagated to the current time),
``open_loop`` (stale sensors: open-loop prediction at the current time) or
``held`` (stale sensors with ``observer.stale_behavior: hold``).

With ``observer.publish: sample`` each sample that arrives in order (and
whose input has arrived) is folded in and its ``corrected`` estimate
published from the subscription callback; the timer still drives
predictions and staleness (`StreamingEstimator.take_arrivals`).  While the
samples flow in order it has nothing to do and runs as a watchdog, at
``observer.sensor_timeout / 10`` (at most 0.1 s, never faster than
``observer.rate``); back at ``observer.rate`` before the first sample, while
stale and while a sample waits (`beam_observer.core.pacing.tick_period_ns`).
The ``rate`` status then counts the samples folded in, and the ticks only
while no sample flows (`beam_observer.core.pacing.updates`).

The node is a thin translation: stamp handling, the status rules,
staleness, the time-jump reset, method switches (and their dwell), queue
bounds and the non-finite reset are in `beam_observer.core.estimator`
(`StreamingEstimator.tick` says what to publish and log), the observer
(built by `beam_observer.core.estimator.make_observer`) in `beam_observer.core`.
Repeated log lines (refusals, stale, outputs flowing again, drops, resets)
are throttled to one per 5 s per kind, with the number suppressed.

On the wire: ``outputs`` and ``inputs`` are taken as serialized bytes
(``raw=True``) and decoded by `beam_observer.recorded.cdr.JointStateReader`
(the expected names compared as bytes, numpy views on the values); bytes that
are not little-endian CDR, run short, or carry an array count past their end
are rejected as ``malformed``; the names and values are then validated by
`read_vector` as before.  ``estimate`` (one pre-encoded buffer per status) and
``innovation`` are written in place and published as bytes (docs/codec.md).
"""

import time

from beam_observer.core import pacing
from beam_observer.core.estimator import (
    make_observer, NS, SampleRejected, STATUSES, StreamingEstimator)
from beam_observer.core.reconfigure import prepare_settings
from beam_observer.core.status import LogThrottle, observer_statuses
from beam_observer.recorded.cdr import JointStateReader, MalformedMessage
from beam_observer.recorded.templates import JointStateTemplate, TemplateSet
from beam_observer.ros import diagnostics
from beam_observer.ros.managed import ManagedNode
from beam_observer.ros.markers import DeflectionMarker
from beam_observer.ros.messages import read_vector, SampleError
from beam_observer.ros.params import (
    AppliedLog, create_publisher, create_subscription, declare_settings, result_qos, sample_qos,
    set_parameters_callback, Subscribed)
from beam_observer.ros.runner import run
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.clock import Clock, ClockChange, ClockType, JumpThreshold
from rclpy.duration import Duration
from sensor_msgs.msg import JointState
from visualization_msgs.msg import Marker


def _decode(reader, raw):
    """Return `reader`'s decode of `raw`; bytes that are not a JointState: ``malformed``."""
    try:
        return reader(raw)
    except MalformedMessage as err:
        raise SampleError('malformed', str(err)) from None


class ObserverNode(ManagedNode):
    """The observer node (see the module docstring; a managed node: `ManagedNode`)."""

    def __init__(self, **kwargs):
        super().__init__('observer_node', 'observer', **kwargs)

    def configure_node(self):
        """Declare and check the parameters; build the model, checks and entities."""
        self.settings = declare_settings(self, 'observer')
        st = self.settings
        self.system, report = st.checked_system(dt=1.0 / st['observer.rate'])
        self.get_logger().info(
            f'{self.system.n_modes} modes, outputs {list(self.system.output_names)}, '
            f'method {st["observer.method"]}, {st["observer.rate"]:g} Hz, gains '
            f'{st.gains.tolist()}; checks:\n' + report.to_text())
        self.report = report
        from beam_observer.config.settings import OBSERVER_ARGUMENTS
        from beam_observer.core.errors import translated
        with translated(OBSERVER_ARGUMENTS):             # the core's names as keys
            self.estimator = StreamingEstimator.from_settings(make_observer(self.system, st), st)
        self.output_names = list(self.system.output_names)
        self.input_names = list(self.system.input_names)
        self.mode_names = list(self.system.mode_names)
        # Encoded once, filled in place per publish and published as bytes; the
        # samples are taken as bytes and decoded with numpy views (docs/codec.md).
        n, n_out = len(self.mode_names), len(self.output_names)
        self._estimate_msg = TemplateSet(self.mode_names, n_position=n, n_velocity=n,
                                         frame_ids=STATUSES)
        self._innovation_msg = JointStateTemplate(self.output_names, n_position=n_out)
        self._read_outputs = JointStateReader(self.output_names)
        self._read_inputs = JointStateReader(self.input_names)
        self._clock_ns = self.clock_ns
        # (composed_node with a plant that drives /clock: its time, `follow_clock`)
        self._now_ns = self._clock_ns if self.plant_time_ns is None else self._plant_now
        self.rejected = {}
        self.last_reject_reason = ''
        self._throttle = LogThrottle(5.0)
        self.rate = diagnostics.RateMeter()
        self.last_publish_wall = None       # wall time of the last estimate published
        self.last_publish_status = None

        qos = sample_qos(st)
        # the hot topics: qos_overrides.<topic>.<publisher|subscription>.<policy> apply
        # (composed_node with the plant: handed over in process, `ManagedNode.in_process`)
        if 'outputs' not in self.in_process:
            create_subscription(self, JointState, 'outputs', self.on_outputs, qos, raw=True)
        if 'inputs' not in self.in_process:
            create_subscription(self, JointState, 'inputs', self.on_inputs,
                                sample_qos(st, 'qos.inputs'), raw=True)
        self.pub_estimate = create_publisher(self, JointState, 'estimate', result_qos(st),
                                             overridable=True, managed=True)
        self.pub_innovation = create_publisher(self, JointState, 'innovation', result_qos(st),
                                               overridable=True, managed=True)
        self.pub_marker = create_publisher(self, Marker, 'deflection', 10)
        self.pub_diag = create_publisher(self, DiagnosticArray, '/diagnostics', 10)
        # subscriber checks for skipping unsubscribed publishes (cheap: params.Subscribed)
        self._estimate_subscribed = Subscribed(self.pub_estimate)
        self._innovation_subscribed = Subscribed(self.pub_innovation)
        self.marker = DeflectionMarker(self.system, st['marker.points'], 'estimate',
                                       (0.9, 0.4, 0.1, 1.0))
        self._next_marker_ns = 0
        self.timer = self.create_timer(1.0 / st['observer.rate'], self.on_timer)
        self._period_ns = self._timer_ns = self.timer.timer_period_ns   # 1 / observer.rate
        self.diag_timer = self.create_timer(st['diagnostics.period'], self.publish_diagnostics,
                                            clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.applied_log = AppliedLog(self, lambda new: f'gains {new.gains.tolist()}, '
                                      f'method {new["observer.method"]}')
        set_parameters_callback(self, lambda: self.settings, prepare=self.prepare_settings)
        self._create_requests()      # ~/reset (service) and ~/set_state (topic)
        # Simulated time restarted or a bag looped: /clock jumps back.
        self._jump_handle = self.get_clock().create_jump_callback(
            JumpThreshold(min_forward=None, min_backward=Duration(nanoseconds=-1)),
            post_callback=self._on_time_jump)

    def activate_node(self):
        """Start again from the initial guess: no sample of before the deactivation is used."""
        if self.estimator.last_now_ns is not None or self.estimator.time_ns is not None:
            self.get_logger().info(self.estimator.restart())
        self._pace()                        # (from the first sample again: the full rate)

    def release_node(self):
        """Release the model and the time-jump callback (cleanup, shutdown, error)."""
        handle = getattr(self, '_jump_handle', None)
        if handle is not None:
            handle.unregister()
            self._jump_handle = None
        self.estimator = self.system = self.report = None

    # -- parameters ----------------------------------------------------------
    def prepare_settings(self, new):
        """
        Check run-time changes and build what they need; return the call that applies them.

        Run in the on-set callback (`set_parameters_callback`): the rules are
        `beam_observer.core.reconfigure.prepare_settings`; a refusal
        (`ParameterError`, `SwitchRefused`) changes nothing; the returned
        call swaps everything in at once after the parameters are set.
        """
        from beam_observer.core.errors import translated
        from beam_observer.config.settings import OBSERVER_ARGUMENTS
        old = self.settings
        with translated(OBSERVER_ARGUMENTS):             # the core's names as keys
            change = prepare_settings(self.estimator, self.system, new, old)

        def apply():
            change()
            if new['diagnostics.period'] != old['diagnostics.period']:
                self.diag_timer.timer_period_ns = int(new['diagnostics.period'] * NS)
            self.settings = new
            self._pace()                        # (observer.publish, observer.sensor_timeout)
            self.applied_log.note(old, new)     # one line per service call (AppliedLog)
        return apply

    # -- requests: ~/reset and ~/set_state -------------------------------------------
    def _create_requests(self):
        """Create ``~/reset`` (std_srvs/Trigger) and the ``~/set_state`` subscription."""
        from std_srvs.srv import Trigger
        self.srv_reset = self.create_service(Trigger, '~/reset', self.on_reset)
        # reliable, as for any command: a state sent once must arrive
        self.sub_set_state = self.create_subscription(JointState, '~/set_state',
                                                      self.on_set_state, 10)

    def on_reset(self, request, response):
        """``~/reset``: back to the initial guess (`StreamingEstimator.request_reset`)."""
        text = self.estimator.request_reset()
        self.get_logger().info(text)
        response.success = True
        response.message = text
        return response

    def on_set_state(self, msg):
        """``~/set_state``: ``mode_1..mode_N``, xi in position, eta in velocity."""
        try:
            xi = read_vector(msg, 'position', self.mode_names)
            eta = read_vector(msg, 'velocity', self.mode_names)
            text = self.estimator.set_state(xi, eta)
        except (SampleError, SampleRejected) as err:
            self._reject('set_state', err)
            return
        self.get_logger().info(text)

    def _requests_status(self, name):
        """Return the ``requests`` status of /diagnostics: resets and states set on request."""
        est = self.estimator
        message = (f'{est.requested_resets} resets (~/reset), {est.states_set} states set '
                   '(~/set_state)')
        if est.last_request:
            message += f'; last: {est.last_request}'
        return diagnostics.status(name, 'requests', diagnostics.OK, message,
                                  {'requested_resets': est.requested_resets,
                                   'states_set': est.states_set})

    # -- state kept in the estimator ------------------------------------------------
    @property
    def stale_since(self):
        """Clock time (ns) the estimator became stale, or None (`StreamingEstimator`)."""
        return self.estimator.stale_since

    @property
    def reset_count(self):
        """Count the resets after the clock jumped back."""
        return self.estimator.reset_count

    # -- intake ----------------------------------------------------------------
    def _log(self, kind, text, level='warning'):
        """Log `text` at most once per 5 s per `kind`, saying how many were suppressed."""
        suppressed = self._throttle(kind)
        if suppressed is None:
            return
        if suppressed:
            text += f' ({suppressed} more suppressed in the last 5 s)'
        logger = self.get_logger()      # one call site per severity (rclpy requires it)
        if level == 'error':
            logger.error(text)
        elif level == 'info':
            logger.info(text)
        else:
            logger.warning(text)

    def _reject(self, topic, err):
        reason = err.reason
        detail = getattr(err, 'detail', None)
        if detail is None:        # the message names the reason first: do not repeat it
            detail = str(err)
            detail = detail[len(reason) + 2:] if detail.startswith(f'{reason}: ') else detail
        self.rejected[(topic, reason)] = self.rejected.get((topic, reason), 0) + 1
        self.last_reject_reason = f'{topic}: {reason}: {detail}'
        self._log(('rejected', topic, reason),
                  f'rejected a message on {topic}: {reason}: {detail}')

    #: The simulated time of a plant of this process that drives /clock, as it last
    #: published it (`follow_clock`); None: the node's own clock.
    plant_time_ns = None
    _clock_ns = None                # the node clock's reader (set by configure)

    def _plant_now(self):
        return self.plant_time_ns

    def follow_clock(self, t_ns):
        """
        Take the simulated time `t_ns` of a plant of this process as it publishes ``/clock``.

        ``composed_node`` (`composed.connect_clock`): the plant hands over its
        sample ``y_k`` within the callback that publishes ``/clock`` at ``t_k``,
        before this node's own ``/clock`` subscription has taken it, so the clock
        would still read ``t_(k-1)`` and ``y_k`` would wait a sample to be folded
        in.  While the plant drives the time, the node's time is the plant's last
        ``t_ns``: a plant that goes back (restarted) resets the estimator at once
        (`StreamingEstimator.time_jumped_back`, before its first sample is
        taken), and the node clock's own jump, taken later, is not a second one.
        ``None``: the plant stopped (deactivated, cleaned up): the node clock
        again (a bag or another simulator may drive ``/clock`` now).
        """
        self.plant_time_ns = t_ns
        if self._clock_ns is None:
            return              # not configured yet: configure picks the time source
        if t_ns is None:
            self._now_ns = self._clock_ns
            return
        self._now_ns = self._plant_now
        last = self.estimator.last_now_ns
        if last is not None and t_ns < last:
            self.get_logger().warning(self.estimator.time_jumped_back(t_ns, time.monotonic()))
            self._pace(t_ns)

    def on_outputs(self, raw):
        """Decode, validate and queue an output sample (`raw`: the serialized JointState)."""
        try:
            msg = _decode(self._read_outputs, raw)
            y = read_vector(msg, 'position', self.output_names)
            now, wall = self._now_ns(), time.monotonic()
            self.estimator.add_output(msg.stamp_ns, y, now, wall)
        except (SampleError, SampleRejected) as err:
            self._reject('outputs', err)
            return
        if self.estimator.publish == 'sample':
            self._publish_arrivals(self.estimator.take_arrivals(now, wall), now)

    def on_inputs(self, raw):
        """Decode, validate and queue an input sample (zero-order hold from its stamp)."""
        try:
            msg = _decode(self._read_inputs, raw)
            u = read_vector(msg, 'effort', self.input_names)
            now = self._now_ns()
            self.estimator.add_input(msg.stamp_ns, u, now)
        except (SampleError, SampleRejected) as err:
            self._reject('inputs', err)
            return
        if self.estimator.publish == 'sample' and self.estimator.pending:
            self._publish_arrivals(self.estimator.take_arrivals(now, time.monotonic()), now)

    def _publish_arrivals(self, tick, now):
        """``publish: sample``: publish what the arrival folded in; pace the timer."""
        if tick is not None:
            self.rate.tick(pacing.updates(self.estimator, tick, timer=False))
            self._publish(tick)
        self._pace(now)

    # -- the fixed-rate update ---------------------------------------------------
    def on_timer(self):
        """Run the estimator's update (`StreamingEstimator.tick`) and publish what it says."""
        now = self._now_ns()
        tick = self.estimator.tick(now, time.monotonic())
        self.rate.tick(pacing.updates(self.estimator, tick, timer=True))
        self._publish(tick)
        self._pace(now)

    def _pace(self, now=None):
        """Run the timer at the period `pacing.tick_period_ns` asks for now."""
        want = pacing.tick_period_ns(self.estimator, self._period_ns,
                                     self._now_ns() if now is None else now)
        if want != self._timer_ns:
            faster = want < self._timer_ns
            self._timer_ns = self.timer.timer_period_ns = want
            if faster:
                self.timer.reset()      # now, not at the end of the watchdog's period

    _LEVELS = {'time_jump': 'warning', 'stale': 'warning', 'flowing': 'info',
               'nonfinite': 'error', 'dropped': 'warning'}

    def _publish(self, tick):
        """Log the events of `tick` and publish its innovation and estimate."""
        if tick is None:
            return
        for kind, text in tick.events:
            if kind == 'time_jump':
                self.get_logger().warning(text)       # never throttled
            else:
                self._log(kind, text, self._LEVELS.get(kind, 'warning'))
        if tick.innovations:
            stamp, innovation = tick.innovations[-1]
            # Unsubscribed topics are skipped (their QoS is volatile: no one
            # could ever receive those messages); a publish costs tens of us.
            if self._innovation_subscribed():
                self.pub_innovation.publish(self._innovation_msg.fill(stamp,
                                                                      position=innovation))
        estimate = tick.estimate
        if estimate is not None:
            self._publish_estimate(*estimate)

    def _publish_estimate(self, stamp_ns, xi, eta, status):
        self.last_publish_wall = time.monotonic()
        self.last_publish_status = status
        consumers = self.consumers.get('estimate')
        if consumers or self._estimate_subscribed():
            raw = self._estimate_msg.fill(status, stamp_ns, xi, eta)
            # first the in-process controller: the command leaves before the publish
            if not self.hand_over('estimate', raw) or self._estimate_subscribed():
                self.pub_estimate.publish(raw)
        rate = self.settings['marker.rate']
        if rate > 0 and stamp_ns >= self._next_marker_ns:
            self._next_marker_ns = stamp_ns + int(NS / rate)
            if self.pub_marker.get_subscription_count():
                self.pub_marker.publish(self.marker.fill(self.get_clock().now().to_msg(), xi))

    def _stale(self, now):
        stale, event = self.estimator.update_stale(now, time.monotonic())
        if event is not None:
            self._log(event[0], event[1], self._LEVELS[event[0]])
            self._pace(now)
        return stale

    def _on_time_jump(self, jump):
        if jump.clock_change != ClockChange.ROS_TIME_NO_CHANGE:
            return          # ROS time switched on or off, not a jump within it
        if self.plant_time_ns is not None:
            return          # the plant of this process drives the time (`follow_clock`)
        if jump.delta.nanoseconds < 0 and self.estimator.last_now_ns is not None:
            self.get_logger().warning(
                self.estimator.time_jumped_back(self._now_ns(), time.monotonic()))
            self._pace()

    # -- diagnostics ---------------------------------------------------------------
    def publish_diagnostics(self):
        """Publish rate, staleness, queues, faults, rejected messages and the check report."""
        name = self.get_fully_qualified_name()
        now = self._now_ns()
        wall = time.monotonic()
        st = self.settings
        ticks = self.rate.count
        rate = self.rate.take(now / NS)
        stale = self._stale(now)
        age = None if self.last_publish_wall is None else wall - self.last_publish_wall
        statuses = [diagnostics.status(name, key, diagnostics.LEVELS[level], message, values)
                    for key, level, message, values in observer_statuses(
                        self.estimator, st, now, wall, rate, ticks, stale, age,
                        self.last_publish_status, self.rejected, self.last_reject_reason,
                        self.report.checks)]
        statuses.append(self._requests_status(name))
        self.pub_diag.publish(diagnostics.array(self.get_clock().now().to_msg(), statuses))


def main(args=None):
    """Run ``observer_node`` (``ros2 run beam_observer observer_node``)."""
    return run(ObserverNode, 'observer_node', args)


if __name__ == '__main__':
    raise SystemExit(main())
