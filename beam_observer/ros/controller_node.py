"""
``controller_node``: observer-based vibration damping, u = -K zbar.

Subscribes ``estimate`` (sensor_msgs/JointState from ``observer_node``: xibar
in ``position``, etabar in ``velocity``, names ``mode_1 .. mode_N``) and, for
each new estimate, publishes ``commands`` (std_msgs/Float64MultiArray, one
value per input: the body force in N, then each piezo moment in N m, the
plant's convention) with ``u = -K zbar``, ``zbar = (xibar, etabar)``.

Design.  K is the discrete LQR of `beam_observer.core.control.design_lqr`
on the observer's N-mode model (``beam.*``, ``modes``, ``output_model``) at
the observer's sample period ``h = 1 / observer.rate``, with the weights
``controller.mode_weights`` (on the modal energies ``xi_j^2 + eta_j^2``)
and ``controller.input_weights`` (on ``u_i^2``).  Before it subscribes, the
node runs the closed-loop spillover check
(`beam_observer.core.control.closed_loop_check`): the plant with
``controller.check_modes`` modes of the same beam and the model's damping
``beam.damping_ratio`` of the same parameter file (the controller knows the
model, not the plant: ``plant.damping_ratio`` is the simulator's own), the
design and the N-mode observer damped alike, the observer with
``observer.gains`` and ``observer.method``, and K, sampled at h, with the
command applied ``d`` samples after the output it answers, for every
``d = 1 .. controller.max_delay`` (the plant node applies a command from its
next sample on: ``d = 1`` when the command arrives within a period).  It
logs what the check found (spectral abscissa, modes damped, left alone,
destabilised) and, if the prediction is unstable, exits at once with status
2 and one line naming ``controller.mode_weights`` (unstable at ``d = 1``)
or ``controller.max_delay`` (unstable at a longer delay).

Stamps.  Float64MultiArray has no header.  The plant holds a command from
the moment it arrives until the next one and applies what it holds over
each step ``[t_k, t_k+1]``; its ``inputs`` topic publishes, stamped
``t_k``, the input it applied over that step.  So the commands carry no
stamp of their own: the estimate's stamp (the output sample ``t_k`` it
answers) goes with a stamped copy, ``commands_stamped``
(sensor_msgs/JointState, u in ``effort``, names ``body_force``,
``piezo_1 ..``, ``header.stamp`` = the estimate's, ``header.frame_id``
``command``, ``zero: disabled``, ``zero: stale``, ``zero: late`` or ``zero: inactive``:
the lifecycle's deactivate, shutdown or error), published only while
someone subscribes.  Matching it with ``inputs`` gives the loop delay:
the first ``t_j`` whose applied input is the command answering ``t_k``
(``bench/bench_control_delay.py``).

Limits.  Each command is clipped to ``controller.limits`` (at most
``plant.input_limits`` of the same parameter file: checked at start and on
every change; the plant clips to its own limits again).  A run-time change
of ``plant.input_limits`` on ``plant_node`` of the same namespace reaches
the controller through ``/parameter_events``: it then clips to the smaller
of the two limits per input, and says so.  Clipped commands are counted and
reported in ``/diagnostics``.

The command policy (`beam_observer.core.command_policy.CommandPolicy`;
docs/control.md "The command policy"): each estimate is answered at most
once and in stamp order (one stamped at or before the newest taken is not
commanded: ``out_of_order``); it is fresh when its status is ``corrected``
or ``predicted`` and its stamp is at most ``controller.estimate_timeout``
behind the node clock and at most ``max_delay`` periods ahead (``future``
otherwise); a command that would reach the plant more than
``controller.max_delay`` periods after its output is not sent (``late``);
on going stale, late or disabled the node commands zero once (the plant
holds the last command), then nothing until a fresh estimate.  The design
(K and the spillover check) is `beam_observer.core.command_policy.ControllerDesign`.

Messages on the wire.  ``estimate`` is taken as its serialized bytes
(``raw=True``) and decoded by `beam_observer.recorded.cdr.JointStateReader`
(the mode names compared as bytes, numpy views on the values; a message
that is not little-endian CDR or runs short is rejected as ``malformed``),
then validated by `read_vector` as before; ``commands`` and
``commands_stamped`` are written into pre-encoded buffers
(`beam_observer.recorded.templates`: one per ``header.frame_id`` status) and
published as bytes, so no message object is built per sample
(docs/codec.md).

Services.  ``~/enable`` (std_srvs/SetBool) sets ``controller.enabled``
through the parameter, so the parameter always says what the node does:
false commands zero once and stops, true resumes with the next fresh
estimate; the calls are counted (``enable_calls``, ``disable_calls`` in the
``commands`` status of ``/diagnostics``).
Any node may call it, set the parameters or publish ``/parameter_events``:
docs/control.md ("Who may change the controller") says how SROS2 closes that.
"""

import time

from beam_observer.config.settings import controller_limits, input_limits
from beam_observer.core.command_policy import (  # noqa: F401 (FRESH_STATUSES: the node's face)
    COMMAND_STATUSES, CommandPolicy, ControllerDesign, FRESH_STATUSES, per_input_values,
    WALL_STALE)
from beam_observer.core.errors import ParameterError
from beam_observer.core.estimator import NS
from beam_observer.recorded.cdr import JointStateReader, MalformedMessage
from beam_observer.recorded.templates import Float64MultiArrayTemplate, TemplateSet
from beam_observer.ros import diagnostics
from beam_observer.ros.managed import ManagedNode
from beam_observer.ros.messages import read_vector, SampleError
from beam_observer.ros.params import (
    create_publisher, declare_settings, set_parameters_callback, Subscribed)
from beam_observer.ros.runner import run
from diagnostic_msgs.msg import DiagnosticArray
import numpy as np
from rcl_interfaces.msg import ParameterEvent
from rclpy.clock import Clock, ClockType
from rclpy.parameter import Parameter
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import SetBool

# Wall period of the staleness check (s).
CHECK_PERIOD = 0.02
# Depth of the estimate subscription and the command publisher: only the newest matters.
DEPTH = 10
# What the node reads of its policy as its own attributes (the tests' and diagnostics' view).
_POLICY_FACE = ('active', 'stop_reason', 'enabled', 'estimates', 'commands', 'zeros_sent',
                'clipped', 'rejected', 'late', 'behind', 'out_of_order', 'future', 'limits',
                'own_limits', 'plant_limits', 'max_delay', 'last_u', 'last_stamp_ns',
                'last_status', 'last_reject', 'stale_events', 'max_periods', 'max_lag_ns',
                'lag_sum_ns', 'estimate_period')


class ControllerNode(ManagedNode):
    """The controller node (see the module docstring; a managed node: `ManagedNode`)."""

    def __init__(self, **kwargs):
        super().__init__('controller_node', 'controller', **kwargs)

    def configure_node(self):
        """Declare and check the parameters; design the controller; build the entities."""
        self.settings = declare_settings(self, 'controller')
        st = self.settings
        self.design = ControllerDesign.from_settings(st)    # ParameterError: exit 2, one line
        self.gain = self.design.gain
        self.system = self.design.system
        self.mode_names = list(self.system.mode_names)
        self.input_names = list(self.system.input_names)
        n_in = len(self.input_names)
        if self.gain.shape != (n_in, 2 * self.system.n_modes):
            raise RuntimeError(f'design_lqr returned K of shape {self.gain.shape}, expected '
                               f'{(n_in, 2 * self.system.n_modes)}')
        self._plant_node = f'{self.get_namespace().rstrip("/")}/plant_node'
        # plant limits: as the parameter file says, until plant_node changes them
        self.policy = CommandPolicy(self.gain, self.design.dt, controller_limits(st),
                                    st['controller.estimate_timeout'],
                                    st['controller.max_delay'], st['controller.enabled'],
                                    plant_limits=input_limits(st))
        self.rate = diagnostics.RateMeter()
        # the messages, encoded once and filled in place (docs/codec.md)
        self._command = Float64MultiArrayTemplate(n_in)
        self._stamped = TemplateSet(self.input_names, n_effort=n_in, frame_ids=COMMAND_STATUSES)
        self._reader = JointStateReader(self.mode_names)

        reliable = QoSProfile(depth=DEPTH, reliability=ReliabilityPolicy.RELIABLE,
                              history=HistoryPolicy.KEEP_LAST)
        self.pub_commands = create_publisher(self, Float64MultiArray, 'commands', reliable,
                                             managed=True)
        self.pub_stamped = create_publisher(self, JointState, 'commands_stamped',
                                            QoSProfile(depth=st['qos.depth'],
                                                       reliability=ReliabilityPolicy.RELIABLE,
                                                       history=HistoryPolicy.KEEP_LAST),
                                            managed=True)
        # subscriber checks (params.Subscribed: a "yes" kept 0.2 s)
        self._commands_subscribed = Subscribed(self.pub_commands)
        self._stamped_subscribed = Subscribed(self.pub_stamped)
        self.pub_diag = create_publisher(self, DiagnosticArray, '/diagnostics', 10)
        if 'estimate' not in self.in_process:     # (composed_node: handed over)
            self.create_subscription(JointState, 'estimate', self.on_estimate, reliable,
                                     raw=True)
        # not gated: a plant.input_limits change while inactive still reaches the limits
        self.create_subscription(ParameterEvent, '/parameter_events', self.on_parameter_event,
                                 QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE),
                                 gated=False)
        self.enable_calls = self.disable_calls = 0
        self.srv_enable = self.create_service(SetBool, '~/enable', self.on_enable)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.check_timer = self.create_timer(CHECK_PERIOD, self.check_stale, clock=steady)
        self.diag_timer = self.create_timer(st['diagnostics.period'], self.publish_diagnostics,
                                            clock=steady)
        set_parameters_callback(self, lambda: self.settings, prepare=self.prepare_settings)
        delays = ', '.join(f'{d}: {a:+.4g}' for d, a in self.design.delay_abscissas.items())
        self.get_logger().info(
            f'u = -K zbar on {self.system.n_modes} observer modes at h = {self.design.dt:g} s '
            f'(observer.rate); |K| = {np.linalg.norm(self.gain):.4g}, limits '
            f'{self.limits.tolist()}, {"enabled" if self.enabled else "disabled"}; '
            f'spillover check against {self.design.n_plant} plant modes: '
            f'{self.design.verdict()}; spectral abscissa (1/s) per delay {delays}: commands '
            f'later than controller.max_delay = {self.max_delay} periods are replaced by zero'
            f'\n{self.design.summary()}')

    def __getattr__(self, name):
        # the policy's state and counters read as the node's (only those of _POLICY_FACE)
        if name in _POLICY_FACE and 'policy' in self.__dict__:
            return getattr(self.__dict__['policy'], name)
        raise AttributeError(name)

    # -- parameters and services ----------------------------------------------------------
    def on_parameter_event(self, msg):
        """Follow ``plant.input_limits`` of the plant node of this namespace."""
        if msg.node != self._plant_node:
            return
        for p in list(msg.new_parameters) + list(msg.changed_parameters):
            if p.name != 'plant.input_limits':
                continue
            values = [float(x) for x in p.value.double_array_value]
            try:
                self.policy.set_limits(plant_limits=per_input_values(values,
                                                                     len(self.input_names)))
            except ValueError as err:
                self._logs(self.policy.warn(
                    'plant_limits', f'{self._plant_node} published plant.input_limits '
                    f'{str(values)[:120]}: {str(err)[:160]}; ignored', time.monotonic()))
                continue
            below = np.any(self.policy.plant_limits < self.policy.own_limits)
            self.get_logger().warning(
                f'{self._plant_node} changed plant.input_limits to {values}: clipping commands '
                f'to {self.limits.tolist()}' + (' (below controller.limits)' if below else ''))

    def on_enable(self, request, response):
        """``~/enable`` (std_srvs/SetBool): set ``controller.enabled`` (the parameter follows)."""
        if request.data:
            self.enable_calls += 1
        else:
            self.disable_calls += 1
        result = self.set_parameters([Parameter('controller.enabled', value=bool(request.data))])
        response.success = bool(result[0].successful)
        response.message = (f'controller.enabled: {str(self.enabled).lower()}'
                            if response.success else result[0].reason)
        return response

    def prepare_settings(self, new):
        """Check a run-time change (a larger ``controller.max_delay``: the check); return apply."""
        if new['controller.max_delay'] > self.max_delay:
            self.design.check_delays(new['controller.max_delay'])   # ParameterError: refused
        limits = controller_limits(new)
        try:
            self.policy._checked_limits(limits, 'controller.limits')
        except ValueError as err:
            raise ParameterError('controller.limits', new['controller.limits'], str(err))
        return lambda: self.apply_settings(new)

    def apply_settings(self, new):
        """Apply validated run-time changes: limits, enabled, timeout, max delay, diagnostics."""
        self.policy.set_limits(controller_limits(new))
        self.policy.set_timeout(new['controller.estimate_timeout'])
        if new['controller.max_delay'] != self.max_delay:
            self.policy.max_delay = new['controller.max_delay']
            report = self.design.reports[self.max_delay]
            self.get_logger().info(
                f'controller.max_delay: {self.max_delay} periods; at that delay the check '
                f'predicts {self.design.verdict(report)}')
        if new['diagnostics.period'] != self.settings['diagnostics.period']:
            self.diag_timer.timer_period_ns = int(round(new['diagnostics.period'] * NS))
        self.settings = new
        self._act(self.policy.set_enabled(new['controller.enabled']))

    def stop_outputs(self):
        """Command zero once before the node stops (the plant holds the last command)."""
        self._act(self.policy.halt('inactive'))

    # -- the loop --------------------------------------------------------------
    def _now_ns(self):
        return self.clock_ns()

    def _logs(self, step):
        log = self.get_logger()
        for level, text in step.logs:
            if level == 'warning':      # (rclpy: one severity per call site)
                log.warning(text)
            else:
                log.info(text)

    def _act(self, step):
        """Publish what the policy decided and log what it says."""
        if step.command is not None:
            stamp, u, frame_id = step.command
            self._publish(self._now_ns() if stamp is None else stamp, u, frame_id)
            if frame_id == 'command':
                self.rate.tick()
        if step.logs:
            self._logs(step)

    def on_estimate(self, raw):
        """
        Decode the estimate, ask the policy, publish what it says (module docstring).

        Parameters
        ----------
        raw : bytes
            The serialized ``sensor_msgs/JointState`` (a raw take).

        """
        wall = time.monotonic()
        try:
            msg = self._reader(raw)
            xi = read_vector(msg, 'position', self.mode_names)
            eta = read_vector(msg, 'velocity', self.mode_names)
        except MalformedMessage as err:
            self._act(self.policy.reject(SampleError('malformed', str(err)), wall))
            return
        except SampleError as err:
            self._act(self.policy.reject(err, wall))
            return
        self._act(self.policy.step(msg.stamp_ns, msg.frame_id, xi, eta, self._now_ns(), wall))

    def _publish(self, stamp, u, what):
        raw = self._command.fill(u)
        # composed_node with the plant: handed over in process; over DDS as well when
        # someone else subscribes (a plant of another process, `record`)
        if not self.hand_over('commands', raw) or self._commands_subscribed():
            self.pub_commands.publish(raw)
        if self._stamped_subscribed():
            self.pub_stamped.publish(self._stamped.fill(what, stamp, effort=u))

    def freshness(self):
        """Return ``(fresh, text)`` of the last estimate now (`CommandPolicy.freshness`)."""
        return self.policy.freshness(self._now_ns(), time.monotonic())

    def check_stale(self):
        """Wall-clock check: an estimate stream that stopped is stale (zero once)."""
        self._act(self.policy.check(self._now_ns(), time.monotonic()))

    # -- diagnostics -----------------------------------------------------------------
    def publish_diagnostics(self):
        """Publish rate, estimate freshness, commands (clipping) and the design check."""
        name = self.get_fully_qualified_name()
        now_s = self._now_ns() / NS
        ticks = self.rate.count
        rate, wall_rate = self.rate.take(now_s)
        expected = self.settings['observer.rate']
        fresh, fresh_text = self.freshness()
        p = self.policy
        statuses = []
        if not p.enabled:
            level, text = diagnostics.OK, 'disabled (controller.enabled: false): no commands'
        elif not p.active:
            level, text = diagnostics.STALE, f'not commanding: {p.stop_reason}'
        elif ticks == 0 or not np.isfinite(rate):
            level, text = diagnostics.STALE, f'{ticks} commands in the last period'
        else:
            level = diagnostics.WARN if rate < 0.9 * expected else diagnostics.OK
            text = (f'{rate:.1f} commands per second (node clock), {wall_rate:.1f} per wall '
                    f'second; the estimate comes at {expected:g} Hz')
        statuses.append(diagnostics.status(
            name, 'rate', level, text,
            {'achieved_hz': f'{rate:.3f}', 'achieved_wall_hz': f'{wall_rate:.3f}',
             'expected_hz': expected, 'commands': p.commands,
             'estimates': p.estimates}))
        period = p.estimate_period
        level = diagnostics.OK if fresh else diagnostics.STALE
        text = fresh_text
        if fresh and (p.rejected or p.out_of_order or p.future):
            level = diagnostics.WARN
        if fresh and period is not None and abs(period - self.design.dt) > 0.05 * self.design.dt:
            level = diagnostics.WARN
            text += (f'; estimates every {period * 1e3:.3f} ms, the design assumed '
                     f'{self.design.dt * 1e3:g} ms (observer.rate)')
        statuses.append(diagnostics.status(
            name, 'estimate', level, text,
            {'fresh': fresh, 'last_status': p.last_status or 'none',
             'last_stamp_s': 'none' if p.last_stamp_ns is None
             else f'{p.last_stamp_ns / NS:.6f}',
             'estimate_period_s': 'none' if period is None else f'{period:.6g}',
             'rejected': p.rejected, 'last_rejected': p.last_reject or 'none',
             'stale_events': p.stale_events, 'out_of_order': p.out_of_order,
             'future': p.future}))
        period_counts = p.take_period()
        clipped_now, behind_now = period_counts['clipped'], period_counts['behind']
        level = diagnostics.WARN if clipped_now else diagnostics.OK
        statuses.append(diagnostics.status(
            name, 'commands', level,
            f'{p.commands} commands, {p.clipped} clipped to the limits '
            f'({clipped_now} in the last period), {p.zeros_sent} zero commands '
            f'(stale, late or disabled); {"commanding" if p.active else "not commanding"}',
            {'enabled': p.enabled, 'active': p.active, 'commands': p.commands,
             'clipped': p.clipped, 'clipped_in_period': clipped_now,
             'zeros_sent': p.zeros_sent, 'last_command': str(p.last_u.tolist())[:200],
             'enable_calls': self.enable_calls, 'disable_calls': self.disable_calls,
             'limits': str(p.limits.tolist())[:200],
             'plant_limits': str(p.plant_limits.tolist())[:200]}))
        n = period_counts['commands']
        late = period_counts['late']
        answered = n + late
        share = late / answered if answered else 0.0
        level = (diagnostics.ERROR if share > 0.1 else diagnostics.WARN if late else
                 diagnostics.OK if n else diagnostics.STALE)
        mean = p.lag_sum_ns / p.commands / NS if p.commands else float('nan')
        if answered:
            text = (f"{late} of the last period's {answered} estimates ({100 * share:.1f} %) "
                    f'late: their command would reach the plant more than '
                    f'controller.max_delay = {p.max_delay} periods (h = {self.design.dt:g} s) '
                    f'after the output, beyond what the check covers: zero sent instead; '
                    f'{behind_now} of {n} commands sent more than one period after '
                    'their output (within the check)')
        else:
            text = 'no estimate answered in the last period'
        statuses.append(diagnostics.status(
            name, 'delay', level, text,
            {'late': p.late, 'late_in_period': late, 'late_share': f'{share:.4g}',
             'commands_in_period': n, 'behind': p.behind,
             'behind_in_period': behind_now, 'max_delay': p.max_delay,
             'max_periods': p.max_periods, 'mean_lag_s': f'{mean:.6g}',
             'max_lag_s': f'{p.max_lag_ns / NS:.6g}'}))
        counts = self.design.counts()
        statuses.append(diagnostics.status(
            name, 'design', diagnostics.OK,
            f'LQR on {self.system.n_modes} modes at h = {self.design.dt:g} s; check against '
            f'{self.design.n_plant} plant modes: {self.design.verdict()}',
            {'spectral_abscissa': f'{self.design.report.spectral_abscissa:.6g}',
             'abscissa_per_delay': ', '.join(
                 f'{d}: {a:.6g}' for d, a in self.design.delay_abscissas.items()),
             'stable': self.design.report.stable, 'damped': len(counts['damped']),
             'unchanged': len(counts['unchanged']),
             'destabilised': len(counts['destabilised']),
             'gain_norm': f'{np.linalg.norm(self.gain):.6g}'}))
        self.pub_diag.publish(diagnostics.array(self.get_clock().now().to_msg(), statuses))


def main(args=None):
    """Run ``controller_node`` (``ros2 run beam_observer controller_node``)."""
    return run(ControllerNode, 'controller_node', args)


if __name__ == '__main__':
    raise SystemExit(main())
