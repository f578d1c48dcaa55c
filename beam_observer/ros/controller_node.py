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
``controller.check_modes`` modes of the same beam and the damping
``plant.damping_ratio`` of the same parameter file, the N-mode observer with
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
``command``, ``zero: disabled``, ``zero: stale`` or ``zero: late``), published only while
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

Delay (fail safe).  The plant applies a command at its first step after
the command arrives, so a command published at node time ``now`` for the
output stamped ``t_k`` is applied ``d = floor((now - t_k) / h) + 1``
periods after that output.  The check covers ``d = 1 .. controller.max_delay``
only: a loop on a loaded machine whose DDS hops take several periods is
unstable with a design tuned for one (measured: the energy grew 0.4 mJ ->
15 J in 4 s).  So a command whose ``d`` would exceed ``controller.max_delay``
is not sent: the node commands zero once instead (frame_id ``zero: late``),
like the stale rule, counts it (``late``) and resumes with the next timely
estimate.  The ``delay`` status in ``/diagnostics`` reports them: WARN when
any estimate of the last diagnostics period was late, ERROR above 10 %;
with the commands sent later than one period (``behind``: applied at ``d =
2 .. max_delay``, inside the check) and the mean and largest lag.

Staleness.  An estimate is fresh when its status (``header.frame_id``) is
``corrected`` or ``predicted`` and its stamp is within
``controller.estimate_timeout`` of the node clock (simulated time under
``use_sim_time``); without any estimate for that long, or for at least
`WALL_STALE` wall seconds (a stopped ``/clock``), the stream is stale.  On
going stale (or on ``controller.enabled: false``) the node publishes zeros
once, because the plant would otherwise hold the last command for ever, then
nothing until a fresh estimate arrives (and it is enabled); it logs both
transitions.  The ``estimate`` status in ``/diagnostics`` is never OK on a
stale estimate.
"""

from array import array
import time

from beam_observer.config.settings import controller_limits, input_limits, mode_weights, per_input
from beam_observer.core.errors import ParameterError
from beam_observer.core.estimator import NS
from beam_observer.ros import diagnostics
from beam_observer.ros.messages import JointStateWriter, read_vector, SampleError, stamp_to_ns
from beam_observer.ros.params import create_publisher, declare_settings, set_parameters_callback
from beam_observer.ros.runner import run
from diagnostic_msgs.msg import DiagnosticArray
import numpy as np
from rcl_interfaces.msg import ParameterEvent
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

# Statuses of `estimate` (observer_node's header.frame_id) that may be commanded on.
FRESH_STATUSES = frozenset(('corrected', 'predicted'))
# Wall seconds without an estimate after which it is stale whatever the clock says.
WALL_STALE = 1.0
# Wall period of the staleness check (s).
CHECK_PERIOD = 0.02
# Repeated warnings: at most one per this many wall seconds per kind.
LOG_THROTTLE = 5.0
# Depth of the estimate subscription and the command publisher: only the newest matters.
DEPTH = 10


class ControllerDesign:
    """
    The gain K and the spillover check's report, from validated settings.

    Parameters
    ----------
    settings : Settings
        The controller's settings.

    Attributes
    ----------
    system : ModalSystem
        The observer's N-mode model.
    dt : float
        The sample period h (s).
    gain : numpy.ndarray
        K, shape ``(n_inputs, 2N)``.
    report : ClosedLoopReport
        `beam_observer.core.control.closed_loop_check`'s findings at delay 1.
    reports : dict
        ``{d: ClosedLoopReport}`` for every delay ``d`` checked
        (`check_delays`: 1 .. ``controller.max_delay``).

    Raises
    ------
    ParameterError
        Naming ``controller.mode_weights`` (with the weights) when the design
        fails or its predicted closed loop is unstable (delay 1); naming
        ``controller.max_delay`` when it is unstable at a delay ``2 ..
        controller.max_delay``; naming ``observer.method`` when the check
        cannot model that observer.

    """

    def __init__(self, settings):
        from beam_observer.core.control import (
            closed_loop_check, ControlDesignError, design_lqr)
        from beam_observer.core.modal import build_system
        st = settings
        self.dt = 1.0 / st['observer.rate']
        self.system = st.system()
        self.n_plant = st['controller.check_modes']
        weights = st['controller.mode_weights']
        try:
            self.gain = np.asarray(design_lqr(self.system, self.dt, mode_weights(st),
                                              per_input(st, 'controller.input_weights')),
                                   dtype=float)
        except (ControlDesignError, np.linalg.LinAlgError, ValueError) as err:
            raise ParameterError('controller.mode_weights', weights,
                                 f'weights for which the LQR design succeeds ({_line(err)})'
                                 ) from None
        plant_system = build_system(st.beam, self.n_plant, st['output_model'])
        method = st['observer.method']
        self._check = lambda d: closed_loop_check(
            self.system, plant_system, st.gains, self.gain, self.dt, method=method, delay=d,
            damping_ratio=st['plant.damping_ratio'])
        try:
            # delay 1: the plant applies a command from its next sample on (module notes)
            self.report = self._check(1)
        except (ControlDesignError, ValueError) as err:
            raise ParameterError('observer.method', method,
                                 f'an observer the spillover check models ({_line(err)})'
                                 ) from None
        self.reports = {1: self.report}
        if not self.report.stable:
            raise ParameterError(
                'controller.mode_weights', weights,
                f'a design whose predicted closed loop with {self.n_plant} plant modes '
                f"(controller.check_modes) is stable (smaller weights, or the beam's "
                f'plant.damping_ratio): '
                f'{self.verdict()}')
        self.check_delays(st['controller.max_delay'])

    def check_delays(self, max_delay):
        """
        Check the closed loop at every delay ``2 .. max_delay`` not checked yet.

        Raises
        ------
        ParameterError
            Naming ``controller.max_delay`` at the first delay whose predicted
            closed loop is unstable (the reports so far are kept).

        """
        for d in range(2, int(max_delay) + 1):
            if d not in self.reports:
                self.reports[d] = self._check(d)
            if not self.reports[d].stable:
                ok = max(x for x in range(1, d) if self.reports[x].stable)
                raise ParameterError(
                    'controller.max_delay', max_delay,
                    f'a delay at which the predicted closed loop with {self.n_plant} plant '
                    f'modes is still stable (here at most {ok}): with the command applied '
                    f'{d} periods after its output, {self.verdict(self.reports[d])}')

    @property
    def delay_abscissas(self):
        """Return ``{d: spectral abscissa}`` (1/s) of every delay checked."""
        return {d: r.spectral_abscissa for d, r in sorted(self.reports.items())}

    def counts(self, report=None):
        """Return how many plant modes are damped, unchanged and destabilised."""
        out = {'damped': [], 'unchanged': [], 'destabilised': []}
        for entry in (report or self.report).per_mode:
            out.setdefault(entry[1], []).append(int(entry[0]))
        return out

    def verdict(self, report=None):
        """Say in one line what the check predicts (abscissa and the destabilised modes)."""
        report = report or self.report
        c = self.counts(report)
        bad = c['destabilised']
        shown = ', '.join(str(j) for j in bad[:8]) + (' ...' if len(bad) > 8 else '')
        less = list(getattr(report, 'less_damped', []))
        slower = (f'; {len(less)} decay more slowly than in open loop' if less and not bad
                  else '')
        return (f'spectral abscissa {report.spectral_abscissa:+.4g} 1/s; '
                f'{len(c["damped"])} modes damped, {len(c["unchanged"])} unchanged, '
                f'{len(bad)} destabilised' + (f' ({shown})' if bad else '') + slower)


def _summary(report):
    """Return the check's findings without the table of every mode (a line per plant mode)."""
    try:
        return report.summary(table=False)
    except TypeError:
        return report.summary()


def _line(err, limit=240):
    text = ' '.join(str(err).split())
    return text if len(text) <= limit else text[:limit - 3] + '...'


class ControllerNode(Node):
    """The controller node (see the module docstring)."""

    def __init__(self, **kwargs):
        super().__init__('controller_node', **kwargs)
        self.settings = declare_settings(self, 'controller')
        st = self.settings
        self.design = ControllerDesign(st)     # ParameterError: exit 2, one line
        self.gain = self.design.gain
        self.system = self.design.system
        self.mode_names = list(self.system.mode_names)
        self.input_names = list(self.system.input_names)
        n_in = len(self.input_names)
        if self.gain.shape != (n_in, 2 * self.system.n_modes):
            raise RuntimeError(f'design_lqr returned K of shape {self.gain.shape}, expected '
                               f'{(n_in, 2 * self.system.n_modes)}')
        self.plant_limits = input_limits(st)     # as the parameter file says, until changed
        self._plant_node = f'{self.get_namespace().rstrip("/")}/plant_node'
        self._apply_limits(st)
        self._timeout_ns = int(st['controller.estimate_timeout'] * NS)
        self.max_delay = st['controller.max_delay']
        # the state of the loop
        self.enabled = st['controller.enabled']
        self.active = False             # the last command published was u = -K zbar
        self.stop_reason = 'no estimate yet'
        self.last_stamp_ns = None       # stamp of the last estimate received
        self.last_status = None
        self.last_estimate_wall = None
        self.last_u = np.zeros(n_in)
        self.estimate_period = None     # running mean of the stamps' spacing (s)
        # counters
        self.estimates = 0
        self.commands = 0
        self.zeros_sent = 0
        self.clipped = 0
        self.clipped_in_period = 0
        self.rejected = 0
        self.last_reject = ''
        self.stale_events = 0
        # the loop's delay: clock minus the stamp answered, when the command goes out
        self._dt_ns = int(round(self.design.dt * NS))
        self.late = 0                   # estimates not answered: d > controller.max_delay
        self.late_in_period = 0
        self.behind = 0                 # commands sent more than one period after their output
        self.behind_in_period = 0
        self.max_periods = 0            # largest d of a command sent
        self.commands_in_period = 0
        self.max_lag_ns = 0
        self.lag_sum_ns = 0
        self._last_log_wall = {}
        self.rate = diagnostics.RateMeter()
        # the messages, built once and filled in place
        self._u = np.zeros(n_in)
        self._z = np.zeros(2 * self.system.n_modes)
        self._command = Float64MultiArray()
        self._command.data = array('d', bytes(8 * n_in))
        self._command_view = np.frombuffer(self._command.data, dtype=float)
        self._stamped = JointStateWriter(self.input_names, ('effort',))

        reliable = QoSProfile(depth=DEPTH, reliability=ReliabilityPolicy.RELIABLE,
                              history=HistoryPolicy.KEEP_LAST)
        self.pub_commands = create_publisher(self, Float64MultiArray, 'commands', reliable)
        self.pub_stamped = create_publisher(self, JointState, 'commands_stamped',
                                            QoSProfile(depth=st['qos.depth'],
                                                       reliability=ReliabilityPolicy.RELIABLE,
                                                       history=HistoryPolicy.KEEP_LAST))
        self.pub_diag = create_publisher(self, DiagnosticArray, '/diagnostics', 10)
        self.create_subscription(JointState, 'estimate', self.on_estimate, reliable)
        self.create_subscription(ParameterEvent, '/parameter_events', self.on_parameter_event,
                                 QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))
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
            f'\n{_summary(self.design.report)}')

    # -- parameters ------------------------------------------------------------
    def _apply_limits(self, st):
        """Clip to ``controller.limits``, or to the plant's limit where that is smaller."""
        self.own_limits = controller_limits(st)
        self.limits = np.minimum(self.own_limits, self.plant_limits)
        self._limit_list = self.limits.tolist()

    def on_parameter_event(self, msg):
        """Follow ``plant.input_limits`` of the plant node of this namespace."""
        if msg.node != self._plant_node:
            return
        for p in list(msg.new_parameters) + list(msg.changed_parameters):
            if p.name != 'plant.input_limits':
                continue
            values = [float(x) for x in p.value.double_array_value]
            n = len(self.input_names)
            if len(values) == 2 and n != 2:
                values = values[:1] + values[1:] * (n - 1)
            if len(values) != n or not all(np.isfinite(x) and x > 0 for x in values):
                self._warn('plant_limits', f'{self._plant_node} published plant.input_limits '
                           f'{str(values)[:120]}: not {n} positive limits; ignored')
                continue
            self.plant_limits = np.array(values)
            self._apply_limits(self.settings)
            below = np.any(self.plant_limits < self.own_limits)
            self.get_logger().warning(
                f'{self._plant_node} changed plant.input_limits to {values}: clipping commands '
                f'to {self._limit_list}'
                + (' (below controller.limits)' if below else ''))

    def prepare_settings(self, new):
        """Check a run-time change (a larger ``controller.max_delay``: the check); return apply."""
        if new['controller.max_delay'] > self.max_delay:
            self.design.check_delays(new['controller.max_delay'])   # ParameterError: refused
        return lambda: self.apply_settings(new)

    def apply_settings(self, new):
        """Apply validated run-time changes: limits, enabled, timeout, max delay, diagnostics."""
        was = self.enabled
        self._apply_limits(new)
        self._timeout_ns = int(new['controller.estimate_timeout'] * NS)
        if new['controller.max_delay'] != self.max_delay:
            self.max_delay = new['controller.max_delay']
            report = self.design.reports[self.max_delay]
            self.get_logger().info(
                f'controller.max_delay: {self.max_delay} periods; at that delay the check '
                f'predicts {self.design.verdict(report)}')
        if new['diagnostics.period'] != self.settings['diagnostics.period']:
            self.diag_timer.timer_period_ns = int(round(new['diagnostics.period'] * NS))
        self.enabled = new['controller.enabled']
        self.settings = new
        if was and not self.enabled:
            self._stop('disabled', 'controller.enabled: false: commanded zero once; no more '
                       'commands until it is true again')
        elif self.enabled and not was:
            self.get_logger().info('controller.enabled: true: commanding from the next fresh '
                                   'estimate')

    # -- the loop --------------------------------------------------------------
    def _warn(self, kind, text):
        wall = time.monotonic()
        if wall - self._last_log_wall.get(kind, -np.inf) >= LOG_THROTTLE:
            self._last_log_wall[kind] = wall
            self.get_logger().warning(text)

    def _info(self, kind, text):
        wall = time.monotonic()
        if wall - self._last_log_wall.get(kind, -np.inf) >= LOG_THROTTLE:
            self._last_log_wall[kind] = wall
            self.get_logger().info(text)

    def _now_ns(self):
        return self.get_clock().now().nanoseconds

    def on_estimate(self, msg):
        """Command ``u = -K zbar`` for a fresh estimate; zero once when it goes stale."""
        wall = time.monotonic()
        try:
            xi = read_vector(msg, 'position', self.mode_names)
            eta = read_vector(msg, 'velocity', self.mode_names)
        except SampleError as err:
            self.rejected += 1
            self.last_reject = str(err)
            self._warn('rejected', f'rejected an estimate: {err} ({self.rejected} rejected)')
            return
        stamp = stamp_to_ns(msg.header.stamp)
        if stamp == self.last_stamp_ns:
            return          # the same sample again (timer publishing): already answered
        if self.last_stamp_ns is not None and stamp > self.last_stamp_ns:
            gap = (stamp - self.last_stamp_ns) / NS
            self.estimate_period = gap if self.estimate_period is None else (
                0.99 * self.estimate_period + 0.01 * gap)
        self.estimates += 1
        self.last_stamp_ns = stamp
        self.last_status = status = msg.header.frame_id
        self.last_estimate_wall = wall
        age = self._now_ns() - stamp
        if status not in FRESH_STATUSES:
            self._stop('stale', f'estimate status {status[:40]!r} (sensors stale): commanded '
                       'zero once; no commands until a corrected estimate arrives')
            return
        if abs(age) > self._timeout_ns:
            self._stop('stale', f'estimate {age / NS:.3f} s old (controller.estimate_timeout '
                       f'{self._timeout_ns / NS:g} s): commanded zero once; no commands '
                       'until a fresh estimate arrives')
            return
        if not self.enabled:
            return
        n = len(xi)
        z = self._z
        z[:n] = xi
        z[n:] = eta
        u = self._u
        np.dot(self.gain, z, out=u)
        np.negative(u, out=u)
        if any(abs(x) > lim for x, lim in zip(u.tolist(), self._limit_list)):
            np.minimum(np.maximum(u, -self.limits, out=u), self.limits, out=u)
            clipped = True
        else:
            clipped = False
        # the plant applies it at its first step after arrival: d periods after the output
        lag = self._now_ns() - stamp
        periods = lag // self._dt_ns + 1
        if periods > self.max_delay:
            self.late += 1
            self.late_in_period += 1
            self._stop('late', f'a command would reach the plant {periods} periods after its '
                       f'output (> controller.max_delay = {self.max_delay}, what the check '
                       f'covers): commanded zero once; {self.late} late so far')
            return
        if not self.active:
            self.active = True
            text = f'commanding u = -K zbar (was: {self.stop_reason})'
            if self.stop_reason == 'late':
                self._info('resumed', text)
            else:
                self.get_logger().info(text)
        if clipped:
            self.clipped += 1
            self.clipped_in_period += 1
        self._publish(stamp, u, 'command')
        self.commands += 1
        self.commands_in_period += 1
        self.rate.tick()
        self.lag_sum_ns += lag
        if lag > self.max_lag_ns:
            self.max_lag_ns = lag
        if periods > self.max_periods:
            self.max_periods = periods
        if periods > 1:
            self.behind += 1
            self.behind_in_period += 1

    def _publish(self, stamp, u, what):
        self._command_view[:] = u
        self.pub_commands.publish(self._command)
        self.last_u[:] = u
        if self.pub_stamped.get_subscription_count():
            self.pub_stamped.publish(self._stamped.fill(stamp, u, frame_id=what))

    def _stop(self, reason, text):
        """Publish zeros once (the plant holds the last command) and stop commanding."""
        if not self.active and self.stop_reason == reason:
            return
        was_active = self.active
        self.active = False
        self.stop_reason = reason
        if was_active or reason == 'disabled':
            self._u[:] = 0.0
            stamp = self.last_stamp_ns if self.last_stamp_ns is not None else self._now_ns()
            self._publish(stamp, self._u, f'zero: {reason}')
            self.zeros_sent += 1
        if reason == 'stale':
            self.stale_events += 1
            self.get_logger().warning(text)
        elif reason == 'late':
            self._warn('late', text)        # (at most every LOG_THROTTLE s: it may be often)
        else:
            self.get_logger().info(text)

    def freshness(self):
        """
        Return ``(fresh, text)``: whether the last estimate may be commanded on now, and why.

        Stale when there is none, when its status is not `FRESH_STATUSES`,
        when its stamp is more than ``controller.estimate_timeout`` from the
        node clock, or when none arrived for ``max(timeout, WALL_STALE)``
        wall seconds.
        """
        if self.last_stamp_ns is None:
            return False, 'no estimate yet'
        timeout = self._timeout_ns / NS
        wall_age = time.monotonic() - self.last_estimate_wall
        age = (self._now_ns() - self.last_stamp_ns) / NS
        if self.last_status not in FRESH_STATUSES:
            return False, f'last estimate is {self.last_status[:40]!r} (sensors stale)'
        if abs(age) > timeout:
            return False, (f'last estimate {age:.3f} s old on the node clock (> '
                           f'controller.estimate_timeout {timeout:g} s)')
        if wall_age > max(timeout, WALL_STALE):
            return False, (f'no estimate for {wall_age:.2f} wall seconds (the clock stopped?)')
        return True, f'last estimate {age * 1e3:.2f} ms old'

    def check_stale(self):
        """Wall-clock check: an estimate stream that stopped is stale (zero once)."""
        if self.active:
            fresh, text = self.freshness()
            if not fresh:
                self._stop('stale', f'{text}: commanded zero once; no commands until a fresh '
                           'estimate arrives')

    # -- diagnostics -----------------------------------------------------------------
    def publish_diagnostics(self):
        """Publish rate, estimate freshness, commands (clipping) and the design check."""
        name = self.get_fully_qualified_name()
        now_s = self._now_ns() / NS
        ticks = self.rate.count
        rate, wall_rate = self.rate.take(now_s)
        expected = self.settings['observer.rate']
        fresh, fresh_text = self.freshness()
        statuses = []
        if not self.enabled:
            level, text = diagnostics.OK, 'disabled (controller.enabled: false): no commands'
        elif not self.active:
            level, text = diagnostics.STALE, f'not commanding: {self.stop_reason}'
        elif ticks == 0 or not np.isfinite(rate):
            level, text = diagnostics.STALE, f'{ticks} commands in the last period'
        else:
            level = diagnostics.WARN if rate < 0.9 * expected else diagnostics.OK
            text = (f'{rate:.1f} commands per second (node clock), {wall_rate:.1f} per wall '
                    f'second; the estimate comes at {expected:g} Hz')
        statuses.append(diagnostics.status(
            name, 'rate', level, text,
            {'achieved_hz': f'{rate:.3f}', 'achieved_wall_hz': f'{wall_rate:.3f}',
             'expected_hz': expected, 'commands': self.commands,
             'estimates': self.estimates}))
        period = self.estimate_period
        level = diagnostics.OK if fresh else diagnostics.STALE
        text = fresh_text
        if fresh and self.rejected:
            level = diagnostics.WARN
        if fresh and period is not None and abs(period - self.design.dt) > 0.05 * self.design.dt:
            level = diagnostics.WARN
            text += (f'; estimates every {period * 1e3:.3f} ms, the design assumed '
                     f'{self.design.dt * 1e3:g} ms (observer.rate)')
        statuses.append(diagnostics.status(
            name, 'estimate', level, text,
            {'fresh': fresh, 'last_status': self.last_status or 'none',
             'last_stamp_s': 'none' if self.last_stamp_ns is None
             else f'{self.last_stamp_ns / NS:.6f}',
             'estimate_period_s': 'none' if period is None else f'{period:.6g}',
             'rejected': self.rejected, 'last_rejected': self.last_reject or 'none',
             'stale_events': self.stale_events}))
        level = diagnostics.WARN if self.clipped_in_period else diagnostics.OK
        statuses.append(diagnostics.status(
            name, 'commands', level,
            f'{self.commands} commands, {self.clipped} clipped to the limits '
            f'({self.clipped_in_period} in the last period), {self.zeros_sent} zero commands '
            f'(stale, late or disabled); {"commanding" if self.active else "not commanding"}',
            {'enabled': self.enabled, 'active': self.active, 'commands': self.commands,
             'clipped': self.clipped, 'clipped_in_period': self.clipped_in_period,
             'zeros_sent': self.zeros_sent, 'last_command': str(self.last_u.tolist())[:200],
             'limits': str(self._limit_list)[:200],
             'plant_limits': str(self.plant_limits.tolist())[:200]}))
        self.clipped_in_period = 0
        n = self.commands_in_period
        late = self.late_in_period
        answered = n + late
        share = late / answered if answered else 0.0
        level = (diagnostics.ERROR if share > 0.1 else diagnostics.WARN if late else
                 diagnostics.OK if n else diagnostics.STALE)
        mean = self.lag_sum_ns / self.commands / NS if self.commands else float('nan')
        if answered:
            text = (f"{late} of the last period's {answered} estimates ({100 * share:.1f} %) "
                    f'late: their command would reach the plant more than '
                    f'controller.max_delay = {self.max_delay} periods (h = {self.design.dt:g} s) '
                    f'after the output, beyond what the check covers: zero sent instead; '
                    f'{self.behind_in_period} of {n} commands sent more than one period after '
                    'their output (within the check)')
        else:
            text = 'no estimate answered in the last period'
        statuses.append(diagnostics.status(
            name, 'delay', level, text,
            {'late': self.late, 'late_in_period': late, 'late_share': f'{share:.4g}',
             'commands_in_period': n, 'behind': self.behind,
             'behind_in_period': self.behind_in_period, 'max_delay': self.max_delay,
             'max_periods': self.max_periods, 'mean_lag_s': f'{mean:.6g}',
             'max_lag_s': f'{self.max_lag_ns / NS:.6g}'}))
        self.late_in_period = 0
        self.behind_in_period = 0
        self.commands_in_period = 0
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
