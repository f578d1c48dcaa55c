"""
``plant_node``: the beam simulated exactly, publishing what sensors would see.

At ``plant.rate`` it publishes, all stamped with the sample time ``t_k``:
``outputs`` (y in ``position``), ``inputs`` (u in ``effort``, held until the
next sample), ``true_state`` (xi in ``position``, eta in ``velocity``) and,
at ``marker.rate``, the true deflection on ``deflection``
(visualization_msgs/Marker).

The plant (`beam_observer.core.projection.build_plant`, which reads
``plant.damping_ratio`` too: structural damping ``2 zeta omega_j`` on every
plant mode, default 0, the paper's lossless beam).  It is richer than
the observer's model: ``plant.modes`` modes (default 100, at least
``modes``) of its own beam (``beam.*`` with the ``plant.beam.*`` overrides),
or, with ``plant.model: fem``, an independent finite-element beam of
``plant.fem.elements`` Hermite-cubic elements (``output_model: physical``
only), advanced exactly with the input held over each step.  The outputs
come from the plant's own field.  ``true_state`` speaks the observer's
language: the plant's deflection and velocity projected on the first
``plant.modes`` modes of the beam the observer assumes (``beam.*``), in its
energy inner product, names ``mode_1 .. mode_<plant.modes>``; for the
matched modal plant (``plant.modes = modes``, no override) it is the plant's
state itself, and the estimation error falls to round-off.  The deflection
marker shows that projected truth.  Impossible combinations (``plant.modes <
modes``, ``fem`` with ``paper`` outputs, a plant sensor outside the beam,
...) exit at start with status 2 and one line naming the parameter
(`Settings.check_plant`); through the parameter service they are refused
naming the parameter too (every ``plant.modes``, ``plant.model``,
``plant.fem.*`` and ``plant.beam.*`` change is structural: refused at run
time).

Input.  The input is the sum of two parts, clipped per input to the
actuator limits ``plant.input_limits`` (the body force in N, each piezo
moment in N m):

- the signal generator ``plant.input.*`` (a disturbance: a shaker driven by
  a signal generator), off with ``plant.input.kind: command``;
- the latest valid command on ``commands`` (std_msgs/Float64MultiArray, one
  value per input, the ros2_control convention): zero until the first one,
  then held until the next one, whether or not its publisher still exists
  (``ros2 topic pub --once`` works), or until ``plant.command_timeout``
  seconds of plant time have passed since it arrived (0 = no timeout); then
  the command part is zero again until a new command arrives.  A command
  that has timed out never comes back.

They add so that a controller (publishing commands at the sample rate) and a
disturbance from the generator can act together, as on a real rig where the
controller's and the disturbance's signals are summed before one amplifier.
A command of the wrong length or with a non-finite value is rejected and
the previous command is held; a finite command beyond the limits is clipped
(the actuator saturates, as a real amplifier would; refusing it would leave
the previous, possibly opposite command in force), counted and warned about
at most once per 5 s.  The generator's amplitude must be within the limit of
its channel (refused at start and at run time otherwise).

Start.  As a simulator starts paused, with ``plant.wait_for_subscribers: n``
(``n > 0``; ``config/beam.yaml`` has 1) the plant publishes nothing, not even
``/clock``, until each of ``outputs``, ``inputs`` and ``true_state`` has at
least ``n`` matched subscriptions (a node of the same ``composed_node``
handed the topic in process counts as one) (for `WAIT_SETTLE` s), so that the first
sample, ``t = 0`` (the paper's start), reaches the observer and the monitor
whatever the order and speed of discovery; after ``plant.wait_timeout`` wall
seconds without them it logs one warning naming the topics and starts anyway
(it does not exit: a plant run alone, or with a recorder only, still runs).
On the wall clock (no ``/clock``) the wait only delays the first sample: the
samples are stamped from the clock time of that first sample on, as before.

Time.  With ``plant.publish_clock: true`` the plant owns simulated time: it
publishes ``/clock`` at ``t_k`` before each sample, at
``plant.real_time_factor`` simulated seconds per wall second (all nodes then
run with ``use_sim_time: true``); if it cannot keep that pace, simulated
time simply runs slower (every node follows ``/clock``).  Otherwise its
samples follow the node clock, stamped ``t_0 + k h`` exactly, one per timer
tick: a plant that cannot keep up falls behind the clock and stays behind
(it never crowds out other nodes to catch up), unless
``plant.max_catch_up`` > 1 lets a late tick publish up to that many samples
due since, so that a short stall is caught up.  Either way the
``lag`` status in /diagnostics reports how far simulated time is behind the
schedule and the steps per wall second achieved against those requested; a
lag beyond `LAG_WARN` seconds is warned about once, and its recovery logged.

Messages on the wire.  ``/clock``, ``inputs``, ``outputs`` and
``true_state`` are written into pre-encoded buffers
(`beam_observer.recorded.templates`) and published as serialized bytes;
``commands`` is taken raw and decoded by
`beam_observer.recorded.cdr.decode_float64_multi_array` (a message that is
not little-endian CDR or runs short is rejected as ``malformed``, the
previous command held).  ``inputs``, ``outputs`` and ``true_state`` are
published only while they have a subscriber (the matched count, read per
sample, is current from the first matched sample on, so a late ``record``
or ``ros2 topic echo`` gets every sample from then); without one the
projection of ``true_state`` is not computed either.  The skipped messages
are counted (``unsubscribed_skips`` in the ``rate`` status).
"""

import time

from beam_observer.config.settings import inherits, input_limits
from beam_observer.core.estimator import NS
from beam_observer.core.plant import clip_to_limits, input_vector
from beam_observer.core.projection import build_plant
from beam_observer.recorded.cdr import decode_float64_multi_array, MalformedMessage
from beam_observer.recorded.templates import ClockTemplate, JointStateTemplate
from beam_observer.ros import diagnostics
from beam_observer.ros.managed import ManagedNode
from beam_observer.ros.markers import DeflectionMarker
from beam_observer.ros.messages import ns_to_stamp
from beam_observer.ros.params import (
    create_publisher, declare_settings, sample_qos, set_parameters_callback, Subscribed)
from beam_observer.ros.runner import run
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
import numpy as np
from rclpy.clock import Clock, ClockType
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from visualization_msgs.msg import Marker

# Lag (s of simulated time behind the schedule) beyond which the plant warns once.
LAG_WARN = 1.0
# Warnings about rejected or clipped commands: at most one per this many wall seconds.
LOG_THROTTLE = 5.0
STALE = DiagnosticStatus.STALE[0]
# The per-sample topics whose subscribers the plant waits for (publisher attributes).
WAIT_TOPICS = {'outputs': 'pub_outputs', 'inputs': 'pub_inputs', 'true_state': 'pub_true'}
# Wall seconds every topic must keep its subscribers before the first sample: the
# publisher sees a subscription before the subscription has matched the publisher, and
# a best-effort sample (outputs, true_state) sent in between is lost; on a loaded machine
# (load 9 on 2 cores) 0.1 s lost the sample at t = 0 of the demo.
WAIT_SETTLE = 0.5


class PlantNode(ManagedNode):
    """The plant simulator node (see the module docstring; a managed node: `ManagedNode`)."""

    _paused_wall = None             # wall time of the last deactivation
    _in_sample = False              # handing the sample over in process (`_sample`)

    def __init__(self, **kwargs):
        super().__init__('plant_node', 'plant', **kwargs)

    def configure_node(self):
        """Declare and check the parameters; build the plant and its publishers."""
        self.settings = declare_settings(self, 'plant')
        st = self.settings
        st.check_plant()            # ParameterError naming the parameter: exit 2
        self.dt_ns = int(round(NS / st['plant.rate']))
        dt = self.dt_ns / NS
        # the plant (modal or finite elements) and its projection on the observer's modes
        # (and plant.noise.*: the same noise as `beam-observer synthesize`)
        self.setup = build_plant(st, dt, st['plant.initial_condition'], noise=True)
        self.plant = self.setup.plant
        self.system = self.plant.system
        self.projection = self.setup.projection
        self.signals = [st.input_signal()]
        self.limits = input_limits(st)
        self._limit_list = self.limits.tolist()
        self.command = None             # the command in force (None: none, or timed out)
        self.command_time = None        # plant time (s) at which it arrived
        self.rejected_commands = 0
        self.clipped_commands = 0       # commands beyond the limits on their own
        self.saturated_steps = 0        # samples whose input (generator + command) was clipped
        self.timed_out_commands = 0
        self._last_log_wall = {}
        self.lag = 0.0                  # s of simulated time behind the schedule
        self.behind = False             # lag beyond LAG_WARN (warned once, until recovered)
        self.max_lag = 0.0
        self._wall0 = None              # monotonic wall time of the first tick
        self._started = False           # simulated time started (`ready_to_start`)
        self._wait_since = None         # wall time the wait for subscribers began
        self._matched_since = None      # wall time every topic had its subscribers
        self.output_names = list(self.system.output_names)
        self.input_names = list(self.system.input_names)
        # true_state: the first plant.modes modes of the observer's beam
        self.mode_names = list(self.setup.observer_system.mode_names)
        # Encoded once, filled in place per sample and published as bytes (docs/codec.md).
        self._inputs_msg = JointStateTemplate(self.input_names, n_effort=len(self.input_names))
        self._outputs_msg = JointStateTemplate(self.output_names,
                                               n_position=len(self.output_names))
        n_true = len(self.mode_names)
        self._true_msg = JointStateTemplate(self.mode_names, n_position=n_true,
                                            n_velocity=n_true)
        self._clock_msg = ClockTemplate()
        self.unsubscribed_skips = 0     # per-sample messages not published: no subscriber
        self._n_true = len(self.mode_names)
        self.step_index = 0
        self.t0_ns = None
        self.rate = diagnostics.RateMeter()

        qos = sample_qos(st)
        # the hot topics: qos_overrides.<topic>.publisher.<policy> apply (params.qos_overrides)
        self.pub_outputs = create_publisher(self, JointState, 'outputs', qos, overridable=True,
                                            managed=True)
        self.pub_inputs = create_publisher(self, JointState, 'inputs',
                                           sample_qos(st, 'qos.inputs'), overridable=True,
                                           managed=True)
        self.pub_true = create_publisher(self, JointState, 'true_state', qos, overridable=True,
                                         managed=True)
        # published only while subscribed (params.Subscribed: a "yes" kept 0.2 s)
        self._outputs_subscribed = Subscribed(self.pub_outputs)
        self._inputs_subscribed = Subscribed(self.pub_inputs)
        self._true_subscribed = Subscribed(self.pub_true)
        self.pub_marker = create_publisher(self, Marker, 'deflection', 10)
        self.pub_diag = create_publisher(self, DiagnosticArray, '/diagnostics', 10)
        self.sub_commands = None                  # (composed_node: handed over)
        if 'commands' not in self.in_process:
            self.sub_commands = self.create_subscription(Float64MultiArray, 'commands',
                                                         self.on_command, 10, raw=True)
        self.marker = DeflectionMarker(self.setup.observer_system, st['marker.points'], 'true',
                                       (0.1, 0.5, 0.9, 1.0))
        self._next_marker_ns = 0
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        if st['plant.publish_clock']:
            self.pub_clock = create_publisher(
                self, ClockMsg, '/clock',
                QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE), managed=True)
            self.t0_ns = 0
            period = dt / st['plant.real_time_factor']
            # A steady timer: under use_sim_time a sim-time timer would wait for
            # the very clock this node is meant to publish.
            self.timer = self.create_timer(period, self.on_timer, clock=steady)
        else:
            self.pub_clock = None
            self.timer = self.create_timer(dt, self.on_timer)
        self.diag_timer = self.create_timer(st['diagnostics.period'], self.publish_diagnostics,
                                            clock=steady)
        set_parameters_callback(self, lambda: self.settings, prepare=self.prepare_settings)
        self.get_logger().info(
            f'plant at {st["plant.rate"]:g} Hz: {self.describe_plant()}; input '
            f'{st["plant.input.kind"]} on {self.input_names[st["plant.input.channel"]]}, '
            f'initial condition {st["plant.initial_condition"]}, actuator limits '
            f'{self.limits.tolist()}'
            + (f', publishing /clock at {st["plant.real_time_factor"]:g}x real time'
               if st['plant.publish_clock'] else ''))

    def activate_node(self):
        """
        Resume where the plant paused: simulated time does not run while inactive.

        With ``plant.publish_clock`` the schedule (``real_time_factor`` times
        the wall time) leaves out the pause; on the node clock the samples
        are re-anchored so that the next one is due now (a gap in the
        stamps, no burst of catch-up samples).
        """
        if self._paused_wall is not None and self._wall0 is not None:
            self._wall0 += time.monotonic() - self._paused_wall
            if self.pub_clock is None and self.t0_ns is not None:
                self.t0_ns = self.get_clock().now().nanoseconds - self.step_index * self.dt_ns
        self._paused_wall = None

    def deactivate_node(self):
        """Note when the plant paused (`activate_node`); it no longer drives the time."""
        self._paused_wall = time.monotonic()
        self.hand_over('clock', None)       # (composed_node: `connect_clock`)

    def release_node(self):
        """Release the plant (cleanup, shutdown, error)."""
        self.plant = self.setup = self.projection = None
        self._paused_wall = None
        self.hand_over('clock', None)       # (composed_node: `connect_clock`)

    def describe_plant(self):
        """Say which plant runs: model, modes or elements, overrides, projection."""
        st = self.settings
        if st['plant.model'] == 'fem':
            what = (f'finite-element beam ({self.system.beam.n_elements} elements, '
                    f'{self.system.n_modes} modes)')
        else:
            what = f'{self.system.n_modes} exact modes'
        overrides = [name for name in st.values if name.startswith('plant.beam.')
                     and not inherits(st[name])]
        if overrides:
            what += ' with ' + ', '.join(overrides)
        zeta = st['plant.damping_ratio']
        what += (f', modal damping 2 zeta omega_j with zeta = {zeta:g} (plant.damping_ratio)'
                 if zeta > 0 else ', lossless (plant.damping_ratio 0)')
        if self.projection.matched:
            what += ', true_state = its state (the beam the observer assumes)'
        else:
            what += f', true_state projected on {len(self.mode_names)} modes of beam.*'
        return f'{what} (the observer models {st["modes"]})'

    def prepare_settings(self, new):
        """
        Build the input signal and limits of validated changes; return the call that applies them.

        Run in the on-set callback (`set_parameters_callback`), so that a
        refusal changes nothing; the returned call (input signal, limits,
        timeout, diagnostics period) runs after the parameters are set.
        """
        signals = [new.input_signal()]
        limits = input_limits(new)

        def apply():
            self.signals = signals
            self.limits = limits
            self._limit_list = limits.tolist()
            if new['diagnostics.period'] != self.settings['diagnostics.period']:
                self.diag_timer.timer_period_ns = int(round(new['diagnostics.period'] * NS))
            self.settings = new
        return apply

    def _warn(self, reason, text):
        """Log `text` as a warning at most once per `LOG_THROTTLE` wall seconds per reason."""
        wall = time.monotonic()
        if wall - self._last_log_wall.get(reason, -np.inf) >= LOG_THROTTLE:
            self._last_log_wall[reason] = wall
            self.get_logger().warning(text)

    def on_command(self, raw):
        """
        Take a command vector u (one value per input), held until the next (or timeout).

        Parameters
        ----------
        raw : bytes
            The serialized ``std_msgs/Float64MultiArray`` (a raw take; its
            layout is checked and ignored).

        """
        try:
            data = decode_float64_multi_array(raw)
        except MalformedMessage as err:
            self.rejected_commands += 1
            self._warn('rejected', f'rejected command: malformed: {str(err)[:200]}; holding '
                       f'the previous input ({self.rejected_commands} rejected)')
            return
        u = np.array(data, dtype=float)
        if u.shape != (self.system.n_inputs,) or not np.all(np.isfinite(u)):
            self.rejected_commands += 1
            self._warn('rejected', f'rejected command {str(data[:8].tolist())[:200]}: '
                       f'expected {self.system.n_inputs} finite values {self.input_names}; '
                       f'holding the previous input ({self.rejected_commands} rejected)')
            return
        if np.any(np.abs(u) > self.limits):
            self.clipped_commands += 1
            self._warn('clipped', f'command {np.array2string(u, precision=4)} beyond '
                       f'plant.input_limits {self.limits.tolist()}: clipped '
                       f'({self.clipped_commands} commands clipped)')
        self.command = u
        # The time it first applies from, which plant.command_timeout counts from: a
        # command handed over in process within a sample (composed_node) arrives before
        # the plant steps past t_k, one over DDS after: both first apply at t_(k+1).
        self.command_time = self.plant.time + (self.plant.dt if self._in_sample else 0.0)

    def _expire_command(self, t):
        """Drop the command in force if it is older than ``plant.command_timeout`` at `t`."""
        timeout = self.settings['plant.command_timeout']
        # (a tolerance of 1e-6 step: a timeout of k steps holds exactly k samples)
        if (self.command is not None and timeout > 0
                and t - self.command_time >= timeout - 1e-6 * self.plant.dt):
            self.command = None
            self.timed_out_commands += 1
            self.get_logger().info(
                f'no command for {timeout:g} s (plant.command_timeout): the command part of '
                'the input is zero until the next command')

    def raw_input(self, t):
        """Return the generator at time `t` (s) plus the command in force, before the limits."""
        u = input_vector(self.signals, self.system.n_inputs, t)     # a new array
        if self.command is not None:
            u += self.command
        return u

    def _clip(self, u):
        """Clip `u` in place to the limits; return whether anything was clipped."""
        return clip_to_limits(u, self.limits, self._limit_list)

    def current_input(self, t):
        """Return the input applied at time `t` (s): `raw_input` clipped to the limits."""
        u = self.raw_input(t)
        self._clip(u)
        return u

    def source(self):
        """Say what drives the input: ``generator``, ``commands`` or both."""
        commanded = self.command is not None
        if self.settings['plant.input.kind'] == 'command':
            return 'commands' if commanded else 'commands (none yet: zero)'
        return 'generator + commands' if commanded else 'generator'

    def ready_to_start(self):
        """
        Return True once simulated time may start (``plant.wait_for_subscribers``).

        Polled from the sample timer before the first sample: each of
        ``outputs``, ``inputs`` and ``true_state`` must have at least
        ``plant.wait_for_subscribers`` matched subscriptions
        (``get_subscription_count``), and keep them for `WAIT_SETTLE` wall
        seconds (the subscription's own side of discovery completes a moment
        after the publisher's); after ``plant.wait_timeout`` wall seconds the
        plant logs which topics lack subscribers and starts anyway.
        """
        if self._started:
            return True
        st = self.settings
        need = st['plant.wait_for_subscribers']
        wall = time.monotonic()
        if self._wait_since is None:
            self._wait_since = wall
            if need > 0:
                self.get_logger().info(
                    f'waiting for {need} subscriber(s) on each of {", ".join(WAIT_TOPICS)} '
                    f'before simulated time starts (plant.wait_for_subscribers; at most '
                    f'{st["plant.wait_timeout"]:g} s, plant.wait_timeout)')
        # (an active node of this process handed the topic counts as a subscription:
        # composed_node; one not activated yet would lose the first samples)
        counts = {name: getattr(self, attr).get_subscription_count()
                  + sum(1 for consume in self.consumers.get(name, ())
                        if getattr(consume, 'taker', self).lifecycle_active)
                  for name, attr in WAIT_TOPICS.items()}
        missing = [f'{name} ({n})' for name, n in counts.items() if n < need]
        if missing:
            self._matched_since = None
            if wall - self._wait_since < st['plant.wait_timeout']:
                return False
            self.get_logger().warning(
                f'no {need} subscriber(s) on {", ".join(missing)} after '
                f'{st["plant.wait_timeout"]:g} s (plant.wait_for_subscribers, '
                'plant.wait_timeout): starting anyway; samples before they are matched reach '
                'no one')
        elif need > 0:
            if self._matched_since is None:
                self._matched_since = wall
            if wall - self._matched_since < WAIT_SETTLE:
                return False
            self.get_logger().info(
                f'subscribers matched after {wall - self._wait_since:.2f} s '
                f'({", ".join(f"{k} {n}" for k, n in counts.items())}): starting at t = 0')
        self._started = True
        return True

    def on_timer(self):
        """Publish the sample at ``t_k`` and advance the plant (see ``plant.max_catch_up``)."""
        if not self._started and not self.ready_to_start():
            return              # paused: no sample, no /clock (plant.wait_for_subscribers)
        if self._wall0 is None:
            self._wall0 = time.monotonic()
        if self.t0_ns is None:
            self.t0_ns = self.get_clock().now().nanoseconds
        count = 1
        catch_up = self.settings['plant.max_catch_up']
        if self.pub_clock is None and catch_up > 1:
            # samples due by now (the one at t_k is due from t_k on)
            due = (self.get_clock().now().nanoseconds - self.t0_ns) // self.dt_ns + 1
            count = int(min(max(due - self.step_index, 1), catch_up))
        for _ in range(count):
            self._sample()

    def _send(self, publisher, subscribed, topic, template, t_ns, field, value):
        """
        Send one per-sample message: to in-process consumers, over DDS to subscribers.

        Neither: nothing is computed (`value` is called only when sent) and the
        skip is counted.  `subscribed`: the publisher's `Subscribed`.
        """
        subscribed = subscribed()
        if not subscribed and not self.consumers.get(topic):
            self.unsubscribed_skips += 1
            return
        raw = template.fill(t_ns, **{field: value()})
        self.hand_over(topic, raw)
        if subscribed:
            publisher.publish(raw)

    def _sample(self):
        """Publish the sample at ``t_k`` and advance the plant to ``t_{k+1}``."""
        t_ns = self.t0_ns + self.step_index * self.dt_ns
        if self.pub_clock is not None:
            self.pub_clock.publish(self._clock_msg.fill(t_ns))
            self.hand_over('clock', t_ns)        # (composed_node: `connect_clock`)
        plant = self.plant
        self._expire_command(plant.time)
        u = self.raw_input(plant.time)
        if self._clip(u):
            self.saturated_steps += 1
        # A per-sample topic nobody subscribes to is not published (the count is
        # current from the first matched sample on: a late `record` gets every
        # sample from then); true_state's projection is not even computed.
        # composed_node with the observer: handed over in process (`hand_over`), the
        # input first (the observer holds it from t_k), then the output.
        self._in_sample = True
        try:
            self._send(self.pub_inputs, self._inputs_subscribed, 'inputs', self._inputs_msg, t_ns,
                       'effort', lambda: u)
            self._send(self.pub_outputs, self._outputs_subscribed, 'outputs', self._outputs_msg,
                       t_ns, 'position', plant.output)
        finally:
            self._in_sample = False
        rate = self.settings['marker.rate']
        marker = (rate > 0 and t_ns >= self._next_marker_ns
                  and self.pub_marker.get_subscription_count())   # volatile: no one would get it
        true_subscribed = self._true_subscribed()
        if true_subscribed or marker:
            if self.projection.matched:
                xi, eta = plant.xi, plant.eta
            else:
                z = self.projection(plant.state)
                xi, eta = z[:self._n_true], z[self._n_true:]
            if true_subscribed:
                self.pub_true.publish(self._true_msg.fill(t_ns, position=xi, velocity=eta))
            else:
                self.unsubscribed_skips += 1
            if marker:
                self._next_marker_ns = t_ns + int(NS / rate)
                self.pub_marker.publish(self.marker.fill(ns_to_stamp(t_ns), xi))
        else:
            self.unsubscribed_skips += 1
        plant.step(u)
        self.step_index += 1
        self.rate.tick()

    def update_lag(self):
        """
        Measure how far simulated time is behind its schedule; warn once past `LAG_WARN`.

        Without ``plant.publish_clock`` the schedule is the node clock (the
        sample ``t_k`` is due at ``t_k``); with it, ``plant.real_time_factor``
        times the wall time since the first sample.

        Returns
        -------
        lag : float
            Simulated seconds behind the schedule (0 when on time).
        wall : float
            Wall seconds since the first sample.

        """
        if self._wall0 is None:
            return 0.0, 0.0
        wall = time.monotonic() - self._wall0
        sim_next = self.step_index * self.dt_ns / NS       # time of the next sample
        if self.pub_clock is None:
            schedule = (self.get_clock().now().nanoseconds - self.t0_ns) / NS
        else:
            schedule = wall * self.settings['plant.real_time_factor']
        self.lag = max(0.0, schedule - sim_next)
        self.max_lag = max(self.max_lag, self.lag)
        if self.lag > LAG_WARN and not self.behind:
            self.behind = True
            self.get_logger().warning(
                f'the plant is {self.lag:.2f} s behind {self._schedule_name()} '
                f'({self.step_index / wall if wall > 0 else float("nan"):.0f} steps per wall '
                f'second of {self._wanted_wall_rate():g} requested): lower plant.rate or '
                'plant.real_time_factor'
                + (', or run on simulated time (plant.publish_clock)' if self.pub_clock is None
                   else ' (on simulated time every node follows /clock: the run is only '
                        'slower)'))
        elif self.behind and self.lag < 0.5 * LAG_WARN:
            self.behind = False
            self.get_logger().info(
                f'the plant has caught up with {self._schedule_name()} '
                f'(lag {self.lag:.3f} s, at most {self.max_lag:.2f} s)')
        return self.lag, wall

    def _schedule_name(self):
        if self.pub_clock is None:
            return 'the clock'
        return f'{self.settings["plant.real_time_factor"]:g}x real time'

    def _wanted_wall_rate(self):
        st = self.settings
        return st['plant.rate'] * (st['plant.real_time_factor'] if st['plant.publish_clock']
                                   else 1.0)

    def publish_diagnostics(self):
        """Publish the achieved rate, the lag behind the schedule and the input source."""
        name = self.get_fully_qualified_name()
        st = self.settings
        t_sim = (self.step_index * self.dt_ns) / NS
        rate, wall_rate = self.rate.take(t_sim)
        wanted_wall = self._wanted_wall_rate()
        level = diagnostics.WARN if np.isfinite(wall_rate) and wall_rate < 0.9 * wanted_wall \
            else diagnostics.OK
        lag, wall = self.update_lag()
        mean_rate = self.step_index / wall if wall > 0 else float('nan')
        if self._wall0 is None:
            lag_level, lag_text = STALE, 'no sample yet'
        else:
            lag_level = diagnostics.WARN if lag > LAG_WARN else diagnostics.OK
            lag_text = (f'simulated time {lag:.3f} s behind {self._schedule_name()}; '
                        f'{mean_rate:.1f} steps per wall second of {wanted_wall:g} requested')
        source = self.source()
        cmd = self.command
        cmd_level = diagnostics.WARN if (self.rejected_commands or self.clipped_commands) \
            else diagnostics.OK
        statuses = [
            diagnostics.status(name, 'rate', level,
                               f'{wall_rate:.1f} samples per wall second of {wanted_wall:g} '
                               'requested',
                               {'requested_hz': st['plant.rate'], 'achieved_wall_hz':
                                f'{wall_rate:.3f}', 'sim_time': f'{t_sim:.6f}',
                                'steps': self.step_index, 'energy': f'{self.plant.energy():.6g}',
                                'unsubscribed_skips': self.unsubscribed_skips}),
            diagnostics.status(name, 'lag', lag_level, lag_text,
                               {'lag_s': f'{lag:.6f}', 'max_lag_s': f'{self.max_lag:.6f}',
                                'sim_time_s': f'{t_sim:.6f}', 'wall_time_s': f'{wall:.6f}',
                                'steps_per_wall_s': f'{mean_rate:.3f}',
                                'requested_steps_per_wall_s': f'{wanted_wall:g}',
                                'behind': self.behind}),
            diagnostics.status(
                name, 'commands', cmd_level,
                f'input from {source}; {self.rejected_commands} commands rejected, '
                f'{self.clipped_commands} clipped to plant.input_limits, '
                f'{self.saturated_steps} samples saturated, {self.timed_out_commands} timed out',
                {'source': source, 'rejected': self.rejected_commands,
                 'clipped': self.clipped_commands, 'saturated_samples': self.saturated_steps,
                 'timed_out': self.timed_out_commands,
                 'command': 'none' if cmd is None else str(cmd.tolist())[:200],
                 'command_age_s': 'none' if cmd is None
                 else f'{self.plant.time - self.command_time:.6f}',
                 'limits': str(self.limits.tolist())[:200]}),
        ]
        self.pub_diag.publish(diagnostics.array(self.get_clock().now().to_msg(), statuses))


def main(args=None):
    """Run ``plant_node`` (``ros2 run beam_observer plant_node``)."""
    return run(PlantNode, 'plant_node', args)


if __name__ == '__main__':
    raise SystemExit(main())
