"""
The controller's design and command policy, without ROS (``controller_node`` is its shell).

`ControllerDesign`
    K = `beam_observer.core.control.design_lqr` on the observer's model and
    the closed-loop spillover check at every command delay ``1 ..
    controller.max_delay`` (refusals name the parameter).
`CommandPolicy`
    What to command for each estimate: ``u = -K zbar`` clipped to the
    limits, or zero once when the stream goes stale, late or disabled, or
    nothing.  Time is injected (the node clock and a wall clock, in
    nanoseconds and seconds), so every rule is tested without ROS
    (``test/test_command_policy.py``).  The rules are in docs/control.md
    ("The command policy"); in short:

    - each estimate is answered at most once and in stamp order: one stamped
      at or before the newest estimate taken is not commanded (counted
      ``out_of_order``);
    - fresh: status ``corrected`` or ``predicted``, stamp at most
      ``controller.estimate_timeout`` behind the node clock and at most
      ``controller.max_delay`` sample periods ahead of it;
    - a command that would reach the plant more than ``max_delay`` periods
      after its output is not sent (``late``);
    - on going stale, late or disabled: zero once (the plant holds the last
      command), then nothing until a fresh estimate.
`per_input_values`
    The one broadcast of per-input parameters (one value: every input; two:
    the body force, then every patch; else one per input).
"""

from dataclasses import dataclass, field
from typing import List, Optional, Tuple

from beam_observer.core.errors import ParameterError
import numpy as np

NS = 1_000_000_000
#: ``header.frame_id`` of ``commands_stamped``: a command, or the reason of a zero.
COMMAND_STATUSES = ('command', 'zero: disabled', 'zero: stale', 'zero: late', 'zero: inactive')
#: Statuses of ``estimate`` (observer_node's header.frame_id) that may be commanded on.
FRESH_STATUSES = frozenset(('corrected', 'predicted'))
#: Wall seconds without an estimate after which it is stale whatever the clock says.
WALL_STALE = 1.0
#: Repeated warnings: at most one per this many wall seconds per kind.
LOG_THROTTLE = 5.0
#: Smallest ``controller.limits`` (and plant limit followed at run time), N or N m: one
#: micro-newton (micro-newton metre) is 10^-7.6 of the default force limit 44.5 N and
#: 10^-5.5 of the default moment limit 0.34 N m, far below what an amplifier of either
#: actuator resolves; below it the clipped loop commands nothing while it says it commands.
LIMIT_MIN = 1e-6


def per_input_values(values, n_inputs) -> np.ndarray:
    """
    Broadcast a per-input parameter to one value per input.

    Parameters
    ----------
    values : sequence of float
        One value (every input), two (the body force, then every piezo
        patch) or `n_inputs` (one per input).
    n_inputs : int
        ``k + 1``: the body force, then one per patch.

    Returns
    -------
    numpy.ndarray
        Shape ``(n_inputs,)``.

    Raises
    ------
    ValueError
        For any other number of values.

    """
    values = [float(x) for x in values]
    n = int(n_inputs)
    if len(values) == 1:
        values = values * n
    elif len(values) == 2 and n != 2:
        values = (values[:1] + values[1:] * (n - 1))[:n]
    if len(values) != n:
        raise ValueError(f'{len(values)} values for {n} inputs (1, 2 or {n})')
    return np.array(values, dtype=float)


def mode_weight_vector(values, n_modes) -> np.ndarray:
    """Return the mode weights per observer mode: one value for all, else 0 after the list."""
    w = [float(x) for x in values]
    n = int(n_modes)
    w = w * n if len(w) == 1 else (w + [0.0] * n)[:n]
    return np.array(w, dtype=float)


def _line(err, limit=240):
    text = ' '.join(str(err).split())
    return text if len(text) <= limit else text[:limit - 3] + '...'


class ControllerDesign:
    """
    The gain K and the spillover check's report.

    Parameters
    ----------
    system : ModalSystem
        The observer's N-mode model.
    plant_system : ModalSystem
        The plant model of the check (``controller.check_modes`` modes).
    gains : array_like
        ``observer.gains`` gamma_s.
    dt : float
        The sample period h = 1 / ``observer.rate`` (s).
    mode_weights, input_weights : array_like
        Per observer mode and per input (`mode_weight_vector`,
        `per_input_values`); `weights_text` is what the refusal echoes.
    method : str
        ``observer.method``.
    damping_ratio : float
        The model's modal damping ``beam.damping_ratio``: of the design's
        model, of the observer the check models, and of the check's plant
        (the controller knows the model, not the plant).
    max_delay : int
        ``controller.max_delay``: delays ``1 .. max_delay`` are checked.
    weights_text : object
        ``controller.mode_weights`` as given (for the refusal).

    Attributes
    ----------
    gain : numpy.ndarray
        K, shape ``(n_inputs, 2N)``.
    report : ClosedLoopReport
        The check's findings at delay 1.
    reports : dict
        ``{d: ClosedLoopReport}`` for every delay checked.

    Raises
    ------
    ParameterError
        Naming ``controller.mode_weights`` when the design fails or its
        predicted closed loop is unstable (delay 1); ``controller.max_delay``
        when it is unstable at a delay ``2 .. max_delay``; ``observer.method``
        when the check cannot model that observer.

    """

    def __init__(self, system, plant_system, gains, dt, mode_weights, input_weights,
                 method='sampled', damping_ratio=0.0, max_delay=1, weights_text=None):
        from beam_observer.core.control import (
            closed_loop_check, ControlDesignError, design_lqr)
        self.dt = float(dt)
        self.system = system
        self.n_plant = plant_system.n_modes
        weights = list(mode_weights) if weights_text is None else weights_text
        try:
            self.gain = np.asarray(design_lqr(system, self.dt, mode_weights, input_weights,
                                              damping_ratio=damping_ratio), dtype=float)
        except (ControlDesignError, np.linalg.LinAlgError, ValueError) as err:
            raise ParameterError('controller.mode_weights', weights,
                                 f'weights for which the LQR design succeeds ({_line(err)})'
                                 ) from None
        gains = np.asarray(gains, dtype=float)
        self._check = lambda d: closed_loop_check(
            system, plant_system, gains, self.gain, self.dt, method=method, delay=d,
            damping_ratio=damping_ratio, model_damping_ratio=damping_ratio)
        try:
            # delay 1: the plant applies a command from its next sample on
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
                f"(controller.check_modes) is stable (smaller weights, or the model's "
                f'beam.damping_ratio): {self.verdict()}')
        self.check_delays(max_delay)

    @classmethod
    def from_settings(cls, settings):
        """
        Build the design from a controller's validated `Settings`.

        Parameters
        ----------
        settings : Settings
            Read: the model (``beam.*``, ``modes``, ``output_model``),
            ``observer.rate``, ``observer.gains``, ``observer.method``,
            ``controller.*`` and ``beam.damping_ratio`` (the model's damping,
            not the plant's: the controller knows the model).

        """
        from beam_observer.core.modal import build_system
        st = settings
        system = st.system()
        plant_system = build_system(st.beam, st['controller.check_modes'], st['output_model'])
        return cls(system, plant_system, st.gains, 1.0 / st['observer.rate'],
                   mode_weight_vector(st['controller.mode_weights'], system.n_modes),
                   per_input_values(st['controller.input_weights'], system.n_inputs),
                   method=st['observer.method'], damping_ratio=st['beam.damping_ratio'],
                   max_delay=st['controller.max_delay'],
                   weights_text=st['controller.mode_weights'])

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

    def summary(self):
        """Return the check's findings without the table of every mode."""
        try:
            return self.report.summary(table=False)
        except TypeError:
            return self.report.summary()


@dataclass
class Step:
    """
    What the node does after one policy call.

    Attributes
    ----------
    command : tuple or None
        ``(stamp_ns, u, frame_id)`` to publish (``frame_id`` ``command`` or
        ``zero: <reason>``), or None: publish nothing.
    status : str
        What happened: ``command``, ``stale``, ``future``, ``late``,
        ``disabled``, ``out_of_order``, ``rejected``, ``enabled`` or ``idle``.
    logs : list of (str, str)
        ``(level, text)`` lines to log now (``info`` or ``warning``; repeated
        warnings already throttled to one per `LOG_THROTTLE` wall seconds).

    """

    command: Optional[Tuple[int, np.ndarray, str]] = None
    status: str = 'idle'
    logs: List[Tuple[str, str]] = field(default_factory=list)


class CommandPolicy:
    """
    The command policy of ``controller_node`` (module docstring, docs/control.md).

    Parameters
    ----------
    gain : numpy.ndarray
        K, shape ``(n_inputs, 2N)``.
    dt : float
        The sample period h (s).
    limits : array_like
        ``controller.limits`` per input (`per_input_values`).
    estimate_timeout : float
        ``controller.estimate_timeout`` (s).
    max_delay : int
        ``controller.max_delay`` (periods).
    enabled : bool
        ``controller.enabled``.
    plant_limits : array_like, optional
        The plant's limits per input (``plant.input_limits``): commands are
        clipped to the smaller of the two.
    future_tolerance : float, optional
        How far (s) an estimate's stamp may be ahead of the node clock and
        still be fresh; default ``max_delay`` sample periods (it follows a
        change of `max_delay`).  On one clock the stamp (the sample time
        ``t_k``) is never ahead.  On simulated time the controller's clock
        is the last ``/clock`` it has read: it trails the plant's by the
        message in flight, and by more when a best-effort ``/clock`` is lost
        or read after the estimate; a stamp that far ahead is a command
        delay of the same size the other way, so the tolerance is the delay
        the spillover check covers.

    Attributes
    ----------
    active : bool
        The last command published was ``u = -K zbar``.
    stop_reason : str
        Why not, when not active.
    counters
        ``estimates`` (every well-formed one received), ``commands``,
        ``zeros_sent``, ``clipped``, ``rejected``,
        ``stale_events``, ``late``, ``behind``, ``out_of_order``, ``future``,
        and the ``*_in_period`` ones `take_period` resets.

    """

    def __init__(self, gain, dt, limits, estimate_timeout, max_delay, enabled=True,
                 plant_limits=None, future_tolerance=None):
        self.gain = np.asarray(gain, dtype=float)
        self.n_inputs, n2 = self.gain.shape
        self.n_modes = n2 // 2
        self.dt = float(dt)
        self._dt_ns = max(1, int(round(self.dt * NS)))
        self._future_ns = (None if future_tolerance is None
                           else int(round(float(future_tolerance) * NS)))
        self.plant_limits = (np.full(self.n_inputs, np.inf) if plant_limits is None
                             else self._checked_limits(plant_limits, 'plant.input_limits'))
        self.set_limits(limits)
        self.set_timeout(estimate_timeout)
        self.max_delay = int(max_delay)
        self.enabled = bool(enabled)
        self.active = False
        self.stop_reason = 'no estimate yet'
        self.last_stamp_ns = None       # the newest estimate taken (answered or not)
        self.last_status = None
        self.last_estimate_wall = None
        self.last_u = np.zeros(self.n_inputs)
        self.estimate_period = None     # running mean of the stamps' spacing (s)
        for name in ('estimates', 'commands', 'zeros_sent', 'clipped', 'clipped_in_period',
                     'rejected', 'stale_events', 'late', 'late_in_period', 'behind',
                     'behind_in_period', 'max_periods', 'commands_in_period', 'max_lag_ns',
                     'lag_sum_ns', 'out_of_order', 'future'):
            setattr(self, name, 0)
        self.last_reject = ''
        self._last_log_wall = {}
        self._u = np.zeros(self.n_inputs)
        self._z = np.zeros(2 * self.n_modes)

    # -- settings ---------------------------------------------------------------------
    def _checked_limits(self, values, name):
        lim = np.asarray(values, dtype=float).reshape(-1)
        if lim.shape != (self.n_inputs,) or not np.all(np.isfinite(lim)) or np.any(
                lim < LIMIT_MIN):
            raise ValueError(f'{name} {str(np.asarray(values).tolist())[:120]}: not '
                             f'{self.n_inputs} finite limits >= {LIMIT_MIN:g} (N, N m)')
        return lim

    def set_limits(self, limits=None, plant_limits=None):
        """
        Set ``controller.limits`` and/or the plant's limits; clip to the smaller per input.

        Raises
        ------
        ValueError
            A limit that is not finite and at least `LIMIT_MIN` (nothing changes).

        """
        own = self.own_limits if limits is None else self._checked_limits(
            limits, 'controller.limits')
        plant = self.plant_limits if plant_limits is None else self._checked_limits(
            plant_limits, 'plant.input_limits')
        self.own_limits, self.plant_limits = own, plant
        self.limits = np.minimum(own, plant)
        self._limit_list = self.limits.tolist()

    def set_timeout(self, estimate_timeout):
        """Set ``controller.estimate_timeout`` (s)."""
        self._timeout_ns = int(float(estimate_timeout) * NS)

    @property
    def future_tolerance_ns(self):
        """How far (ns) a fresh stamp may be ahead of the node clock (``future_tolerance``)."""
        if self._future_ns is not None:
            return self._future_ns
        return max(1, self.max_delay) * self._dt_ns

    @property
    def timeout(self):
        """``controller.estimate_timeout`` (s)."""
        return self._timeout_ns / NS

    def set_enabled(self, enabled) -> Step:
        """Enable or disable; disabling commands zero once (the plant holds the last command)."""
        was, self.enabled = self.enabled, bool(enabled)
        step = Step()
        if was and not self.enabled:
            self._stop(step, 'disabled', 'controller.enabled: false: commanded zero once; no '
                       'more commands until it is true again', None)
        elif self.enabled and not was:
            step.status = 'enabled'
            step.logs.append(('info', 'controller.enabled: true: commanding from the next '
                              'fresh estimate'))
        return step

    def halt(self, reason: str = 'inactive') -> Step:
        """
        Stop commanding because the node stops (lifecycle deactivate, shutdown, error).

        Commands zero once if the last command was not zero already (the plant
        holds the last command it received), as disabling does; commanding
        resumes with the next fresh estimate after `reason` has gone.
        """
        step = Step()
        self._stop(step, reason, f'{reason}: commanded zero once; no commands until active '
                   'again', None)
        return step

    # -- logging ----------------------------------------------------------------------
    def _throttled(self, step, kind, level, text, wall):
        if wall is None or wall - self._last_log_wall.get(kind, -np.inf) >= LOG_THROTTLE:
            if wall is not None:
                self._last_log_wall[kind] = wall
            step.logs.append((level, text))

    def warn(self, kind, text, wall) -> Step:
        """Return a step that logs `text` unless a `kind` warning went out < LOG_THROTTLE ago."""
        step = Step()
        self._throttled(step, kind, 'warning', text, wall)
        return step

    # -- the loop ---------------------------------------------------------------------
    def age_text(self, age_ns):
        """Say how old a stamp is against the clock: never a negative age."""
        if age_ns < 0:
            return f'stamped {-age_ns / NS:.3f} s ahead of the node clock'
        return f'{age_ns / NS:.3f} s old'

    def reject(self, reason, wall) -> Step:
        """Count a malformed estimate (wrong names or sizes, non-finite values)."""
        self.rejected += 1
        self.last_reject = str(reason)
        step = Step(status='rejected')
        self._throttled(step, 'rejected', 'warning',
                        f'rejected an estimate: {reason} ({self.rejected} rejected)', wall)
        return step

    def step(self, stamp_ns, status, xi, eta, now_ns, wall) -> Step:
        """
        Answer one estimate.

        Parameters
        ----------
        stamp_ns : int
            Its stamp (the output sample ``t_k`` it answers), ns.
        status : str
            Its status (``header.frame_id``).
        xi, eta : array_like
            ``xibar``, ``etabar`` (N each, already checked finite).
        now_ns : int
            The node clock (ns), read as the command would go out.
        wall : float
            A monotonic wall clock (s).

        Returns
        -------
        Step
            The command to publish (or None), the status and the log lines.

        """
        step = Step()
        stamp = int(stamp_ns)
        self.estimates += 1
        last = self.last_stamp_ns
        if last is not None and last - now_ns > self.future_tolerance_ns:
            last = self.last_stamp_ns = None      # the clock went back past it: start afresh
        if last is not None and stamp <= last:
            self.out_of_order += 1
            step.status = 'out_of_order'
            self._throttled(step, 'out_of_order', 'warning',
                            f'an estimate stamped {stamp / NS:.6f} s, not after the last one '
                            f'taken ({last / NS:.6f} s): not commanded ({self.out_of_order} '
                            'so far)', wall)
            return step
        age = int(now_ns) - stamp
        if status not in FRESH_STATUSES:
            self._take(stamp, status, wall)
            self._stop(step, 'stale', f'estimate status {str(status)[:40]!r} (sensors stale): '
                       'commanded zero once; no commands until a corrected estimate arrives',
                       wall)
            return step
        if -age > self.future_tolerance_ns:
            # not taken: a stamp from the future must not hold back the timely ones after it
            self.future += 1
            self._stop(step, 'stale', f'estimate {self.age_text(age)} (more than '
                       f'{self.future_tolerance_ns / NS:g} s, controller.max_delay periods, '
                       'ahead): '
                       'commanded zero once; no commands until a fresh estimate arrives',
                       wall, status='future')
            return step
        self._take(stamp, status, wall)
        if age > self._timeout_ns:
            self._stop(step, 'stale', f'estimate {self.age_text(age)} (controller.'
                       f'estimate_timeout {self.timeout:g} s): commanded zero once; no '
                       'commands until a fresh estimate arrives', wall)
            return step
        if not self.enabled:
            step.status = 'disabled'
            return step
        z, u = self._z, self._u
        n = self.n_modes
        z[:n] = xi
        z[n:] = eta
        np.dot(self.gain, z, out=u)
        np.negative(u, out=u)
        clipped = any(abs(x) > lim for x, lim in zip(u.tolist(), self._limit_list))
        if clipped:
            np.minimum(np.maximum(u, -self.limits, out=u), self.limits, out=u)
        # the plant applies it at its first step after arrival: d periods after the output
        lag = max(0, age)
        periods = lag // self._dt_ns + 1
        if periods > self.max_delay:
            self.late += 1
            self.late_in_period += 1
            self._stop(step, 'late', f'a command would reach the plant {periods} periods after '
                       f'its output (> controller.max_delay = {self.max_delay}, what the check '
                       f'covers): commanded zero once; {self.late} late so far', wall)
            return step
        if not self.active:
            self.active = True
            text = f'commanding u = -K zbar (was: {self.stop_reason})'
            if self.stop_reason == 'late':
                self._throttled(step, 'resumed', 'info', text, wall)
            else:
                step.logs.append(('info', text))
        if clipped:
            self.clipped += 1
            self.clipped_in_period += 1
        self.last_u[:] = u
        step.command = (stamp, u, 'command')
        step.status = 'command'
        self.commands += 1
        self.commands_in_period += 1
        self.lag_sum_ns += lag
        self.max_lag_ns = max(self.max_lag_ns, lag)
        self.max_periods = max(self.max_periods, periods)
        if periods > 1:
            self.behind += 1
            self.behind_in_period += 1
        return step

    def _take(self, stamp, status, wall):
        """Mark an estimate as taken: later ones must be newer."""
        if self.last_stamp_ns is not None and stamp > self.last_stamp_ns:
            gap = (stamp - self.last_stamp_ns) / NS
            self.estimate_period = gap if self.estimate_period is None else (
                0.99 * self.estimate_period + 0.01 * gap)
        self.last_stamp_ns = stamp
        self.last_status = status
        self.last_estimate_wall = wall

    def _stop(self, step, reason, text, wall, status=None):
        """Command zeros once (the plant holds the last command) and stop commanding."""
        step.status = status or reason
        if not self.active and self.stop_reason == reason:
            return
        was_active = self.active
        self.active = False
        self.stop_reason = reason
        if was_active or reason == 'disabled':
            self._u[:] = 0.0
            self.last_u[:] = 0.0
            stamp = self.last_stamp_ns
            step.command = (stamp, self._u, f'zero: {reason}')
            self.zeros_sent += 1
        if reason == 'stale':
            self.stale_events += 1
            step.logs.append(('warning', text))
        elif reason == 'late':
            self._throttled(step, 'late', 'warning', text, wall)   # (it may be often)
        else:
            step.logs.append(('info', text))

    def freshness(self, now_ns, wall) -> Tuple[bool, str]:
        """
        Return ``(fresh, text)``: whether the last estimate may be commanded on now, and why.

        Stale when there is none, when its status is not `FRESH_STATUSES`,
        when its stamp is more than ``estimate_timeout`` behind the node clock
        or more than the future tolerance ahead, or when none arrived for
        ``max(timeout, WALL_STALE)`` wall seconds.
        """
        if self.last_stamp_ns is None:
            return False, 'no estimate yet'
        age = int(now_ns) - self.last_stamp_ns
        if self.last_status not in FRESH_STATUSES:
            return False, f'last estimate is {str(self.last_status)[:40]!r} (sensors stale)'
        if age > self._timeout_ns:
            return False, (f'last estimate {self.age_text(age)} on the node clock (> '
                           f'controller.estimate_timeout {self.timeout:g} s)')
        if -age > self.future_tolerance_ns:
            return False, f'last estimate {self.age_text(age)} (the clock went back?)'
        wall_age = wall - self.last_estimate_wall
        if wall_age > max(self.timeout, WALL_STALE):
            return False, f'no estimate for {wall_age:.2f} wall seconds (the clock stopped?)'
        if age < 0:
            return True, f'last estimate stamped {-age / 1e6:.2f} ms ahead of the node clock'
        return True, f'last estimate {age / 1e6:.2f} ms old'

    def check(self, now_ns, wall) -> Step:
        """Periodic wall-clock check: an estimate stream that stopped is stale (zero once)."""
        step = Step()
        if self.active:
            fresh, text = self.freshness(now_ns, wall)
            if not fresh:
                self._stop(step, 'stale', f'{text}: commanded zero once; no commands until a '
                           'fresh estimate arrives', wall)
        return step

    def take_period(self) -> dict:
        """Return the per-period counters (clipped, late, behind, commands) and reset them."""
        out = {'clipped': self.clipped_in_period, 'late': self.late_in_period,
               'behind': self.behind_in_period, 'commands': self.commands_in_period}
        self.clipped_in_period = self.late_in_period = 0
        self.behind_in_period = self.commands_in_period = 0
        return out
