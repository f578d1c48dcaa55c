"""
``monitor_node``: the squared estimation error ``||z - zbar||^2`` at matched stamps.

Subscribes ``true_state`` (from the plant) and ``estimate`` (from the
observer), pairs messages with equal stamps, and publishes at each match:

``error_norm_sq`` (std_msgs/Float64)
    ``||e_N||^2`` over the observer's ``N`` modes, in the units of the modal
    state squared (kg m^2/s^2).
``error`` (sensor_msgs/JointState)
    ``Delta_j`` in ``position``, ``delta_j`` in ``velocity``, same stamp.
``state_error_sq`` (std_msgs/Float64)
    The whole error in the energy norm: ``||e_N||^2`` plus the truth's modes
    beyond ``N`` (where the estimate is zero), so always ``>=
    error_norm_sq``.
``deflection_error`` (std_msgs/Float64)
    RMS over `GRID_POINTS` equally spaced points of ``[0, l]`` of ``w(x, t) -
    wbar(x, t)`` (m), from the truth's modes and the estimate's.

These follow `beam_observer.core.projection` (`error_norm_sq`,
`state_error_sq`, `deflection_error`).  ``true_state`` carries the first
``M`` modes of the observer's beam, ``mode_1 .. mode_M`` with ``N <= M <=
max(N, plant.modes)`` (the plant node publishes ``M = plant.modes``); a
message with other names is rejected (``wrong_names``).  It logs
``||e||^2`` and ``state_error_sq`` once per ``monitor.log_period`` and
reports in ``/diagnostics`` how many orders of magnitude ``||e||^2`` has
fallen since the first match, the last ``state_error_sq`` and
``deflection_error``, and the share of ``state_error_sq`` beyond mode ``N``
(the spillover floor that no observer of ``N`` modes can remove).
A message that `read_vector` refuses is counted per topic and reason, and
the last one is echoed in the ``error`` status and logged as a WARN at most
once per 5 s per reason, cut short (see `beam_observer.ros.messages.cut`).

Matching and the one-source guard (`MatchingBuffer`, `SingleSource`) are
in the core, `beam_observer.core.matching`, which says how they work.

On the wire: ``true_state`` and ``estimate`` are taken as serialized bytes
(with their message info, for the one-source guard) and decoded by
`beam_observer.recorded.cdr.JointStateReader`; bytes that are not a
little-endian CDR JointState are rejected as ``malformed``.  The four
results are written into pre-encoded buffers and published as bytes, each
only while it has a subscriber (docs/codec.md).

Freshness
    ``||e||^2`` is fresh while a match happened within `STALE_AFTER` seconds
    in the node clock (simulated time under ``use_sim_time``) and in wall
    time.  Otherwise the ``error`` status is STALE (level 3) and says why:
    no true state, no estimate, a stream that lags the other by more than
    the buffer holds (it can never match), or stamps that never coincide.
"""

import math
import time

from beam_observer.core.estimator import NS
from beam_observer.core.matching import (
    arrive, buffers_status, CLEAN_RUN, error_status, MatchingBuffer, orders_fallen,
    publishers_status, QUIET, share_beyond_n, SingleSource, why_stale)
from beam_observer.core.projection import deflection_grid, error_blocks, GRID_POINTS
from beam_observer.recorded.cdr import JointStateReader, MalformedMessage
from beam_observer.recorded.templates import Float64Template, JointStateTemplate
from beam_observer.ros import diagnostics
from beam_observer.ros.managed import ManagedNode
from beam_observer.ros.messages import cut, describe_names, read_vector, SampleError
from beam_observer.ros.params import (
    create_publisher, create_subscription, declare_settings, result_qos, sample_qos,
    set_parameters_callback, Subscribed)
from beam_observer.ros.runner import message_info_callback, run
from diagnostic_msgs.msg import DiagnosticArray
import numpy as np
from rclpy.clock import Clock, ClockType
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64

# ||e||^2 is stale when no stamp has matched for this long (s, node clock or wall).
STALE_AFTER = 1.0
# Seconds (wall) between two WARN lines of one kind.
LOG_EVERY = 5.0


class MonitorNode(ManagedNode):
    """The monitor node (see the module docstring; a managed node: `ManagedNode`)."""

    def __init__(self, **kwargs):
        super().__init__('monitor_node', 'monitor', **kwargs)

    def configure_node(self):
        """Declare and check the parameters; build the deflection grid and the entities."""
        self.settings = declare_settings(self, 'monitor')
        self.n_modes = self.settings['modes']
        self.mode_names = [f'mode_{j + 1}' for j in range(self.n_modes)]
        # the truth: up to plant.modes modes of the observer's beam
        self.n_truth_max = max(self.n_modes, self.settings['plant.modes'])
        self.truth_names = [f'mode_{j + 1}' for j in range(self.n_truth_max)]
        self._truth_names = {}          # M -> names, built on first use
        # w(x_i) = sum_j xi_j W_j(x_i) / omega_j on the deflection grid, shape (M, p)
        self.grid = deflection_grid(self.settings.system(self.n_truth_max).spectrum,
                                    GRID_POINTS)
        self.last_state = None          # state_error_sq at the last match
        self.last_deflection = None     # deflection_error at the last match (m)
        self.truth_modes = None         # M of the last true_state used
        n = len(self.mode_names)
        self._error_msg = JointStateTemplate(self.mode_names, n_position=n, n_velocity=n)
        self._norm_msg, self._state_msg, self._deflection_msg = (
            Float64Template(), Float64Template(), Float64Template())
        # the truth's names (mode_1 .. mode_M) are learned from its messages
        self._readers = {'true_state': JointStateReader(),
                         'estimate': JointStateReader(self.mode_names)}
        self.true = MatchingBuffer('true_state')
        self.estimates = MatchingBuffer('estimate')
        self.first = None
        self.first_stamp = None
        self.last = None
        self.last_stamp = None
        self.last_match_node = None     # node clock (ns) at the last match
        self.last_match_wall = None     # time.monotonic() at the last match
        self.started_wall = time.monotonic()
        self.matches = 0
        self.rejected = {}
        self.last_reject = ''
        self.restarts = 0
        self._next_log_ns = None
        self._last_warn = {}
        self._reported_drops = 0
        qos = sample_qos(self.settings)
        # (msg, info) callbacks that the events executor can call too
        # the hot topics: qos_overrides.<topic>.<publisher|subscription>.<policy> apply
        sub_true = create_subscription(self, JointState, 'true_state',
                                       message_info_callback(self.on_true), qos, raw=True)
        sub_est = create_subscription(self, JointState, 'estimate',
                                      message_info_callback(self.on_estimate), qos, raw=True)
        self.sources = {'true_state': SingleSource('true_state', sub_true),
                        'estimate': SingleSource('estimate', sub_est)}
        self.pub_norm = create_publisher(self, Float64, 'error_norm_sq', result_qos(self.settings),
                                         overridable=True, managed=True)
        self.pub_error = create_publisher(self, JointState, 'error', result_qos(self.settings),
                                          overridable=True, managed=True)
        self.pub_state = create_publisher(self, Float64, 'state_error_sq',
                                          result_qos(self.settings), managed=True)
        self.pub_deflection = create_publisher(self, Float64, 'deflection_error',
                                               result_qos(self.settings), managed=True)
        self.pub_diag = create_publisher(self, DiagnosticArray, '/diagnostics', 10)
        # each result only while subscribed (params.Subscribed)
        self._subscribed = [Subscribed(p) for p in (
            self.pub_norm, self.pub_error, self.pub_state, self.pub_deflection)]
        self.diag_timer = self.create_timer(self.settings['diagnostics.period'],
                                            self.publish_diagnostics,
                                            clock=Clock(clock_type=ClockType.STEADY_TIME))
        set_parameters_callback(self, lambda: self.settings, self._apply)

    def _apply(self, new):
        """Apply validated changes (diagnostics period), after they are set (post-set)."""
        if new['diagnostics.period'] != self.settings['diagnostics.period']:
            self.diag_timer.timer_period_ns = int(round(new['diagnostics.period'] * NS))
        self.settings = new

    @property
    def last_true_stamp(self):
        """Newest ``true_state`` stamp received since the last restart (ns), or None."""
        return self.true.newest

    def _warn(self, kind, text):
        """Log `text` as a WARN at most once per `LOG_EVERY` wall seconds per `kind`."""
        wall = time.monotonic()
        if wall - self._last_warn.get(kind, -math.inf) >= LOG_EVERY:
            self._last_warn[kind] = wall
            self.get_logger().warning(cut(text, 400))

    def _names_of(self, msg, topic):
        """Return the names a message on `topic` must carry: N, or for the truth its own M."""
        if topic == 'estimate':
            return self.mode_names
        m = len(msg.name)
        names = self._truth_names.get(m)
        if names is None:
            if not self.n_modes <= m <= self.n_truth_max:
                raise SampleError('wrong_names', f'expected mode_1 .. mode_M with '
                                  f'{self.n_modes} <= M <= {self.n_truth_max} (plant.modes), '
                                  f'got {describe_names(msg.name)}')
            names = self._truth_names[m] = self.truth_names[:m]
        return names

    def _read(self, raw, topic):
        try:
            try:
                msg = self._readers[topic](raw)
            except MalformedMessage as err:
                raise SampleError('malformed', str(err)) from None
            names = self._names_of(msg, topic)
            xi = read_vector(msg, 'position', names)
            eta = read_vector(msg, 'velocity', names)
        except SampleError as err:
            key = (topic, err.reason)
            self.rejected[key] = self.rejected.get(key, 0) + 1
            self.last_reject = f'{topic}: {err}'
            self._warn(key, f'rejected a message on {topic}: {err}')
            return None
        return msg.stamp_ns, xi, eta

    def _admit(self, topic, info):
        source = self.sources[topic]
        was_mixed = source.mixed
        ok = source.admit(info)
        if source.mixed and not was_mixed:
            # what is waiting may be mixed already; orders fallen restart afterwards
            (self.estimates if topic == 'estimate' else self.true).clear()
            self.first = self.first_stamp = None
            self.get_logger().error(cut(
                f'{source.publishers} publishers on {topic} send interleaved messages '
                f'({self.publisher_names(topic)}): matching paused, their messages are not '
                'mixed into one error', 600))
        elif was_mixed and not source.mixed:
            left = ('one publisher left' if source.publishers <= 1 else
                    f'one stream for {QUIET:g} s ({source.publishers} publishers matched)')
            self.get_logger().warning(
                f'{left} on {topic}: matching resumes once {CLEAN_RUN} messages in a row run '
                'clean; orders fallen are counted from the next match')
        return ok

    def publisher_names(self, topic):
        """Name the publishers matched on `topic`: ``/ns/node (gid 01.0f...)``, comma separated."""
        resolved = self.sources[topic].subscription.topic_name
        infos = self.get_publishers_info_by_topic(resolved)
        return cut(', '.join(
            f'{i.node_namespace.rstrip("/")}/{i.node_name} (gid {bytes(i.endpoint_gid).hex()})'
            for i in infos) or 'none', 600)

    def on_true(self, msg, info):
        """Store the true state (`msg`: its serialized bytes); match a waiting estimate."""
        self._receive(msg, info, 'true_state', self.true, self.estimates)

    def on_estimate(self, msg, info):
        """Match the estimate (`msg`: its serialized bytes) with the true state of its stamp."""
        self._receive(msg, info, 'estimate', self.estimates, self.true)

    def _receive(self, msg, info, topic, mine, other):
        """Admit and read a message on `topic`, file it in `mine`, match it against `other`."""
        if not self._admit(topic, info):
            return
        got = self._read(msg, topic)
        if got is None:
            return
        stamp, xi, eta = got
        if mine.newest is not None and stamp < mine.newest - NS:
            if mine is self.true:
                self._restart(stamp)
            else:
                mine.clear()          # the observer reset: its old stamps cannot match
        self._arrive(stamp, (xi, eta), mine, other)

    def _arrive(self, stamp, value, mine, other):
        now = self.clock_ns()
        outcome, got = arrive(mine, other, stamp, value, now)
        if outcome == 'match':
            true, est = (value, got) if mine is self.true else (got, value)
            self._match(stamp, true, est, now)
        elif outcome == 'kept' and got:
            self._warn(('dropped', mine.topic),
                       f'{mine.topic} buffer full ({len(mine)} kept, bounds {mine.keep} '
                       f'messages and {mine.keep_ns / NS:g} s): {mine.dropped} dropped unmatched')

    def _restart(self, stamp):
        """True-state stamps went back (plant restarted): start matching afresh."""
        self.restarts += 1
        self.get_logger().warning(
            f'true_state stamps jumped back from {self.true.newest / NS:.3f} s to '
            f'{stamp / NS:.3f} s (plant restarted?): matching restarts, orders fallen are '
            'counted from the next match')
        self.true.clear()
        self.estimates.clear()
        self.first = self.first_stamp = self.last = self.last_stamp = None
        self.last_state = self.last_deflection = self.truth_modes = None
        self.last_match_node = self.last_match_wall = None
        self._next_log_ns = None

    def _match(self, stamp, true, est, now):
        n = self.n_modes
        xi, eta = true
        m = xi.size
        # the three measures of beam_observer.core.projection, on a block of one
        e2, state, deflection = (float(v[0]) for v in error_blocks(
            (xi[None], eta[None]), np.concatenate(est)[None], self.grid))
        self.last_state, self.last_deflection, self.truth_modes = state, deflection, m
        self.matches += 1
        self.last_match_node = now
        self.last_match_wall = time.monotonic()
        if self.first is None:
            self.first, self.first_stamp = e2, stamp
        self.last, self.last_stamp = e2, stamp
        # Unsubscribed topics are skipped, as in the observer: their QoS is
        # volatile, so no one could ever receive those messages, and a
        # publish costs tens of us (the error JointState most).
        norm, error, state_sq, defl = self._subscribed
        if norm():
            self.pub_norm.publish(self._norm_msg.fill(e2))
        if error():
            self.pub_error.publish(self._error_msg.fill(stamp, position=xi[:n] - est[0],
                                                        velocity=eta[:n] - est[1]))
        if state_sq():
            self.pub_state.publish(self._state_msg.fill(state))
        if defl():
            self.pub_deflection.publish(self._deflection_msg.fill(deflection))
        period_ns = int(self.settings['monitor.log_period'] * NS)
        if self._next_log_ns is None or stamp >= self._next_log_ns:
            self._next_log_ns = stamp + period_ns
            self.get_logger().info(f't = {stamp / NS:9.3f} s  ||e||^2 = {e2:.3e}  '
                                   f'orders fallen {self.orders_fallen():5.1f}  '
                                   f'state_error_sq = {state:.3e}  '
                                   f'deflection_error = {deflection:.3e} m')

    def share_beyond_n(self):
        """Return the share of the last ``state_error_sq`` beyond mode ``N`` (nan before)."""
        return share_beyond_n(self.last_state, self.last)

    def orders_fallen(self):
        """Return ``log10(||e(first)||^2 / ||e(last)||^2)`` (nan before two matches)."""
        return orders_fallen(self.first, self.last)

    def match_age(self):
        """
        Return how long ago the last match was, ``(node clock s, wall s)``.

        Both are inf before the first match (since a restart).  A node clock
        that went back counts as age 0 there (the wall age still counts).
        """
        if self.last_match_wall is None:
            return math.inf, math.inf
        node = max(0, self.clock_ns() - self.last_match_node) / NS
        return node, time.monotonic() - self.last_match_wall

    def is_fresh(self):
        """Whether ``||e||^2`` is fresh: a match within `STALE_AFTER` in node and wall time."""
        node, wall = self.match_age()
        return node <= STALE_AFTER and wall <= STALE_AFTER

    def why_stale(self):
        """Say why nothing has matched lately (`beam_observer.core.matching.why_stale`)."""
        return why_stale(self.sources, (self.true, self.estimates), self.started_wall,
                         time.monotonic(), self.clock_ns(), STALE_AFTER)

    def publish_diagnostics(self):
        """Publish `diagnostic_statuses` on ``/diagnostics``."""
        self.pub_diag.publish(diagnostics.array(self.get_clock().now().to_msg(),
                                                self.diagnostic_statuses()))

    def diagnostic_statuses(self):
        """
        Return the statuses ``error``, ``buffers`` and ``publishers``.

        ``error`` is OK while ``||e||^2`` is fresh (WARN if messages were
        rejected) and STALE otherwise, saying why; ``buffers`` is WARN when
        unmatched messages were dropped since the last report; ``publishers``
        is WARN with several publishers on a topic, ERROR once their
        messages interleave (matching paused).
        """
        name = self.get_fully_qualified_name()
        total = sum(self.rejected.values())
        node_age, wall_age = self.match_age()
        lag = (None if self.true.newest is None or self.estimates.newest is None
               else f'{(self.true.newest - self.estimates.newest) / NS:.6f}')
        values = {'matches': self.matches, 'error_norm_sq': self.last,
                  'first_error_norm_sq': self.first,
                  'orders_fallen': f'{self.orders_fallen():.2f}',
                  'last_stamp': f'{(self.last_stamp or 0) / NS:.6f}',
                  'age_node_s': f'{node_age:.3f}', 'age_wall_s': f'{wall_age:.3f}',
                  'stale_after_s': STALE_AFTER, 'estimate_lag_s': lag,
                  'plant_restarts': self.restarts, 'rejected': total,
                  'state_error_sq': self.last_state, 'deflection_error_m': self.last_deflection,
                  'share_beyond_mode_n': f'{self.share_beyond_n():.6g}',
                  'observer_modes': self.n_modes, 'truth_modes': self.truth_modes}
        values.update({f'rejected.{t}.{r}': n for (t, r), n in sorted(self.rejected.items())})
        if total:
            values['last_rejected'] = self.last_reject
        level, message = error_status(
            self.is_fresh(), self.last, self.orders_fallen(), self.share_beyond_n(),
            self.last_state, self.last_deflection, self.n_modes, (node_age, wall_age),
            self.why_stale, total, self.last_reject)
        level_b, message_b, values_b, self._reported_drops = buffers_status(
            (self.true, self.estimates), self._reported_drops)
        level_p, message_p, values_p = publishers_status(self.sources, self.publisher_names)
        levels = diagnostics.LEVELS
        return [diagnostics.status(name, 'error', levels[level], message, values),
                diagnostics.status(name, 'buffers', levels[level_b], message_b, values_b),
                diagnostics.status(name, 'publishers', levels[level_p], message_p, values_p)]


def main(args=None):
    """Run ``monitor_node`` (``ros2 run beam_observer monitor_node``)."""
    return run(MonitorNode, 'monitor_node', args)


if __name__ == '__main__':
    raise SystemExit(main())
