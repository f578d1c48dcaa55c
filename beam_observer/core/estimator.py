"""
Stamp-ordered processing of streamed samples around an `Observer`.

The observer node delivers samples as they arrive; this class folds them into
the observer in stamp order, never arrival order, so the estimate does not
depend on transport latency.  It knows nothing of ROS: stamps are integer
nanoseconds and ``now`` is passed in, as robot_localization's filter core
takes injected time, so it is tested without any middleware.  The publishing
policy is here too, so that the node only translates: `tick` returns an
`Estimate` to publish with its status, the innovations and the events to
log; `configure` sets every timing rule at once.  A recording whose samples
arrive at their own stamps is folded in by `run_at_stamps` in one pass
(`beam_observer.core.stamp_run`).

The rules (reorder window, input coverage and waits, no rewind, the future
bound, staleness on the node clock and the wall clock, bounded queues, method
switches and their dwell, non-finite resets, the statuses and publishing
modes, the clock going back) are listed in docs/ros_nodes.md, "The
estimator's rules".
"""

import heapq
import itertools
import math
import time
from typing import List, NamedTuple, Optional, Tuple

from beam_observer.core.errors import ParameterError
from beam_observer.core.observers import build_observer
from beam_observer.core.stamp_run import StampRun, StampRunner  # noqa: F401 (StampRun)
from beam_observer.core.units import NS
import numpy as np

QUEUE_LIMIT = 100_000        # entries per queue (outputs, inputs)
QUEUE_AGE = 10.0             # s: entries queued longer than this (at least) are dropped

# What a published estimate is (its header.frame_id): see `StreamingEstimator.tick`.
STATUSES = ('corrected', 'predicted', 'open_loop', 'held')
PUBLISH_MODES = ('timer', 'sample')      # observer.publish
STALE_BEHAVIORS = ('predict', 'hold')    # observer.stale_behavior
# The wall-clock staleness test (`StreamingEstimator.stale`) fires after
# max(sensor_timeout, WALL_STALE_MIN) s of wall time without an output.  It is
# there only for a clock that stopped (simulated time paused, the /clock
# publisher gone): the ROS clock then does not advance, so the clock test never
# fires and old samples would pass for fresh.  It must not fire on a healthy
# stream, whose wall spacing is the clock spacing divided by the real-time
# factor of a simulation (plant.real_time_factor < 1 stretches it) plus the
# scheduling stalls of a loaded machine (tens to hundreds of ms on two shared
# cores); with the default sensor_timeout of 0.1 s those would flip the status
# for nothing.  Half a second keeps a stopped clock detected within a second.
WALL_STALE_MIN = 0.5


def make_observer(system, settings, initial_state=None):
    """
    Build the model observer that ``observer.method`` names, from `settings`.

    Parameters
    ----------
    system : ModalSystem
        The model.
    settings : beam_observer.config.settings.Settings
        ``observer.method``, ``observer.rate``, ``observer.gains``, the
        ``observer.kalman.*`` noise model and the model's damping
        ``beam.damping_ratio`` are read.
    initial_state : ndarray, shape (2N,), optional
        The initial guess; zero by default.

    Returns
    -------
    ObserverInterface
        See `beam_observer.core.observers.build_observer`.

    """
    return build_observer(system, settings['observer.method'], 1.0 / settings['observer.rate'],
                          settings.gains, settings['observer.kalman.measurement_sigma'],
                          settings['observer.kalman.process_sigma'], initial_state,
                          settings['beam.damping_ratio'])


class Estimate(NamedTuple):
    """An estimate to publish: ``(xibar, etabar)`` at `stamp_ns`, and what it is (`STATUSES`)."""

    stamp_ns: int
    xi: np.ndarray
    eta: np.ndarray
    status: str


class Tick(NamedTuple):
    """
    What one update gives the node to publish and to log.

    ``estimate`` is None when nothing is due; ``innovations`` lists
    ``(stamp_ns, y - C1 xibar)`` for every output folded in, in stamp order;
    ``events`` lists ``(kind, text)`` for the log: ``time_jump``, ``stale``,
    ``flowing``, ``nonfinite``, ``dropped``.  The arrays may be views of the
    observer's state: use them before the next call.
    """

    estimate: Optional[Estimate]
    innovations: List[Tuple[int, np.ndarray]]
    events: List[Tuple[str, str]]


class SampleRejected(ValueError):
    """A sample that is not used, with a short ``reason`` for counting and a ``detail``."""

    def __init__(self, reason, detail):
        self.reason = reason
        self.detail = detail
        super().__init__(f'{reason}: {detail}')


class SwitchRefused(ParameterError):
    """A method change that would come before the running method has run its dwell."""


def _seconds_to_ns(name, value):
    value = float(value)
    if not (math.isfinite(value) and 0.0 <= value <= 1e6):
        raise ParameterError(name, value, 'a finite number of seconds in [0, 1e6]')
    return int(round(value * NS))


def check_timing(reorder_window, max_future, input_wait, sensor_timeout=None):
    """
    Return the timing rules in nanoseconds after checking them (`StreamingEstimator.set_timing`).

    Raises
    ------
    ParameterError
        A value that is not a finite number of seconds in ``[0, 1e6]``.

    """
    return (_seconds_to_ns('reorder_window', reorder_window),
            _seconds_to_ns('max_future', max_future),
            _seconds_to_ns('input_wait', input_wait),
            None if sensor_timeout is None
            else _seconds_to_ns('sensor_timeout', sensor_timeout))


def settings_timing(settings):
    """Return the `StreamingEstimator.configure` arguments that `settings` gives."""
    return {'reorder_window': settings['observer.reorder_window'],
            'max_future': settings['observer.max_future'],
            'input_wait': settings['observer.input_wait'],
            'sensor_timeout': settings['observer.sensor_timeout'],
            'predict_to_current_time': settings['observer.predict_to_current_time'],
            'stale_behavior': settings['observer.stale_behavior'],
            'publish': settings['observer.publish']}


class StreamingEstimator(StampRunner):
    """
    Feed an observer from streams of stamped samples.

    Parameters
    ----------
    observer : Observer or KalmanObserver
        The model observer (its ``dt`` is the nominal step ``h``); anything
        with the interface of `beam_observer.core.observer_base.OBSERVER_INTERFACE`.
    reorder_window : float
        Seconds a sample waits before it is folded in (``>= 0``).
    max_future : float
        Seconds ahead of ``now`` beyond which a sample is rejected.
    input_wait : float
        Seconds (from its arrival) an output waits for the input stream to
        cover its stamp (``0``: never wait).
    sensor_timeout : float
        Seconds without an arriving output after which the estimator is
        stale (`stale`).
    queue_limit : int
        Most entries in each queue.
    queue_age : float
        Entries queued for more than this many seconds (or the longest
        legitimate wait, if longer) are dropped.

    """

    def __init__(self, observer, reorder_window=0.0, max_future=0.5, input_wait=0.5,
                 sensor_timeout=0.1, queue_limit=QUEUE_LIMIT, queue_age=QUEUE_AGE):
        self.observer = observer
        self.predict_to_current_time = False
        self.stale_behavior = 'predict'
        self.publish = 'timer'
        self.wall_timeout = None          # None: max(sensor_timeout, WALL_STALE_MIN)
        self.set_timing(reorder_window, max_future, input_wait, sensor_timeout)
        self.queue_limit = int(queue_limit)
        self.queue_age_ns = _seconds_to_ns('queue_age', queue_age)
        self._seq = itertools.count()
        n_inputs = observer.system.n_inputs
        self._zero_u = np.zeros(n_inputs)
        self.nonfinite_resets = 0         # the state became non-finite and was reset
        self.last_nonfinite_ns = None
        self.dropped = {'outputs': 0, 'inputs': 0}   # queue overflow or age
        self.reset_count = 0              # resets because the clock jumped back
        self.last_reset = ''
        self.last_reset_wall = None       # wall time (s) of the last such reset
        self.stale_since = None           # clock time the estimator became stale
        self._stale_logged = False        # that stale spell was logged (then: flowing again)
        self.requested_resets = 0         # `request_reset` (the node's ~/reset)
        self.states_set = 0               # `set_state` (the node's ~/set_state)
        self.last_request = ''            # a short account of the last of those two
        self.restarts = 0                 # `restart` (a managed node activated again)
        self._last_now_ns = None
        self._seen_nonfinite = 0
        self._seen_dropped = 0
        self.reset()

    @classmethod
    def from_settings(cls, observer, settings):
        """Build one with the timing and publishing rules of `settings` (`configure`)."""
        est = cls(observer)
        est.configure(**settings_timing(settings))
        return est

    def configure(self, reorder_window=None, max_future=None, input_wait=None,
                  sensor_timeout=None, predict_to_current_time=None, stale_behavior=None,
                  publish=None, wall_timeout=None):
        """
        Set the timing and publishing rules, all or nothing (None: unchanged).

        Parameters
        ----------
        reorder_window, max_future, input_wait, sensor_timeout : float
            Seconds (see the class parameters).
        predict_to_current_time : bool
            Publish the estimate predicted to ``now`` (``predicted``) instead
            of the one at the last sample stamp (``corrected``).
        stale_behavior : {'predict', 'hold'}
            While stale: the open-loop prediction at ``now`` (``open_loop``)
            or the last estimate at its stamp (``held``).
        publish : {'timer', 'sample'}
            ``timer``: samples are folded in and the estimate published by
            `tick` only.  ``sample``: `take_arrivals` folds in each sample
            that is in order as soon as it arrives (`take_arrivals`); `tick`
            still drives the rest.
        wall_timeout : float
            Seconds of wall time without an output after which `stale` says
            so (a clock that stopped); ``max(sensor_timeout,
            WALL_STALE_MIN)`` by default (see `WALL_STALE_MIN` for why).

        Raises
        ------
        ParameterError
            A value out of range; nothing is changed.

        """
        timing = self.check_configuration(reorder_window, max_future, input_wait,
                                          sensor_timeout, stale_behavior=stale_behavior,
                                          publish=publish, wall_timeout=wall_timeout)
        self.reorder_window_ns, self.max_future_ns, self.input_wait_ns = timing[:3]
        if timing[3] is not None:
            self.sensor_timeout_ns = timing[3]
        if predict_to_current_time is not None:
            self.predict_to_current_time = bool(predict_to_current_time)
        if stale_behavior is not None:
            self.stale_behavior = stale_behavior
        if publish is not None:
            self.publish = publish
        if wall_timeout is not None:
            self.wall_timeout = float(wall_timeout)

    def check_configuration(self, reorder_window=None, max_future=None, input_wait=None,
                            sensor_timeout=None, predict_to_current_time=None,
                            stale_behavior=None, publish=None, wall_timeout=None):
        """
        Raise `ParameterError` if `configure` would refuse these values; change nothing.

        Returns
        -------
        tuple
            The timing rules in ns (`check_timing`).

        """
        timing = check_timing(
            self.reorder_window_ns / NS if reorder_window is None else reorder_window,
            self.max_future_ns / NS if max_future is None else max_future,
            self.input_wait_ns / NS if input_wait is None else input_wait,
            sensor_timeout)
        if stale_behavior is not None and stale_behavior not in STALE_BEHAVIORS:
            raise ParameterError('stale_behavior', stale_behavior,
                                 ' or '.join(STALE_BEHAVIORS))
        if publish is not None and publish not in PUBLISH_MODES:
            raise ParameterError('publish', publish, ' or '.join(PUBLISH_MODES))
        if wall_timeout is not None:
            _seconds_to_ns('wall_timeout', wall_timeout)
        return timing

    def set_timing(self, reorder_window, max_future, input_wait, sensor_timeout=None):
        """
        Set the timing rules (seconds), all or nothing (`configure` with these four).

        Raises
        ------
        ParameterError
            A value that is not a finite number of seconds in ``[0, 1e6]``.

        """
        self.configure(reorder_window, max_future, input_wait, sensor_timeout)

    def reset(self):
        """Forget all samples and return the observer to its initial guess."""
        self.observer.reset()
        self._outputs = []
        self._inputs = []
        self.time_ns = None              # time of the estimate
        self.last_output_ns = None       # stamp of the last folded-in output
        self.spacing_ns = 0              # between the last two folded-in outputs (0: unknown)
        self.last_arrival_ns = None      # clock time the last output arrived
        self.last_arrival_wall = None    # wall time (s) the last output arrived
        self.u_held = self._zero_u.copy()
        self.processed = 0
        self.skipped_duplicates = 0
        self.latest_input_ns = None      # newest input stamp received
        self.input_gaps = 0              # outputs folded in without input coverage
        self.folded_since_switch = 0     # samples the current observer has folded in
        self.open_loop_inputs = 0        # inputs consumed open loop while stale

    def restart(self) -> str:
        """
        Start again after a pause (a managed node activated again); return the log line.

        Every queued sample is forgotten and the estimate returns to the
        initial guess, as after the clock jumped back, but not counted as a
        fault: the samples of after the pause start a new time line (an
        old estimate propagated over the pause would be stale).
        """
        at = 'before any sample' if self.time_ns is None else f'at {self.time_ns / NS:.6f} s'
        self.reset()
        self._last_now_ns = None
        self.stale_since = None
        self._stale_logged = False
        self.restarts += 1
        return (f'restarted from the initial guess (last estimate {at}; samples of the pause '
                f'not used; {self.restarts} restarts)')

    # -- requests from outside (the node's ~/reset and ~/set_state) ---------------
    def request_reset(self) -> str:
        """
        Return the estimate to the initial guess on request; return the log line.

        Unlike `reset` (the clock jumped back: every queued sample is
        forgotten), the time line is kept: the estimate at ``time_ns`` becomes
        the initial guess, and the samples that follow are folded in from it,
        so the error starts again from its initial value (the paper's start
        when the initial guess is zero).  Counted in ``requested_resets``; the
        samples folded in since the last switch start again from 0 (a switch
        right after it must wait the running method's dwell, as after a
        start).
        """
        self.observer.reset()
        self.folded_since_switch = 0
        self.requested_resets += 1
        at = 'before any sample' if self.time_ns is None else f'at {self.time_ns / NS:.6f} s'
        self.last_request = f'reset to the initial guess {at}'
        return (f'estimate reset to the initial guess on request {at} '
                f'({self.requested_resets} requested resets)')

    def set_state(self, xi, eta) -> str:
        """
        Set the estimate to ``(xi, eta)`` (robot_localization's ``set_pose``); return the log line.

        Parameters
        ----------
        xi, eta : array_like, shape (N,)
            ``xibar`` and ``etabar`` on the observer's N modes; finite.

        Raises
        ------
        SampleRejected
            ``wrong_length`` or ``non_finite``; the estimate is unchanged.

        Notes
        -----
        The state replaces the estimate at its current time ``time_ns`` (the
        stamp of the last sample folded in; the samples after it are folded in
        from the new state), as `request_reset` does with the initial guess.
        Counted in ``states_set``.

        """
        n = self.observer.system.n_modes
        values = []
        for name, v in (('position', xi), ('velocity', eta)):
            try:
                a = np.array(v, dtype=float).reshape(-1)
            except (TypeError, ValueError):
                raise SampleRejected('not_numbers', f'{name} is not a list of numbers') from None
            if a.shape != (n,):
                raise SampleRejected('wrong_length', f'{name} has {a.size} values, expected {n}')
            if not np.all(np.isfinite(a)):
                raise SampleRejected('non_finite', f'{name} contains NaN or Inf')
            values.append(a)
        self.observer.xi = values[0]
        self.observer.eta = values[1]
        self.folded_since_switch = 0
        self.states_set += 1
        at = 'before any sample' if self.time_ns is None else f'at {self.time_ns / NS:.6f} s'
        norm = float(values[0] @ values[0] + values[1] @ values[1])
        self.last_request = f'state set {at} (|zbar|^2 = {norm:.6g})'
        return f'estimate set on request {at} ({self.states_set} states set)'

    # -- method switches -----------------------------------------------------
    def switch(self, observer, name='observer.method', value=None):
        """
        Replace the observer by `observer` (fresh), copying the state and nothing else.

        Parameters
        ----------
        observer : Observer or KalmanObserver
            A newly built observer, of any method.
        name, value
            The parameter (and its new value) that asked for the switch, for
            the refusal.

        Raises
        ------
        SwitchRefused
            The running observer has folded in fewer samples than its
            ``dwell``: switching now could expand the error (the refusal says
            how long to wait).  Nothing is changed.

        """
        self.check_switch(observer, name, value)
        old = self.observer
        observer.xi[:] = old.xi
        observer.eta[:] = old.eta
        self.observer = observer
        self.folded_since_switch = 0

    def check_switch(self, observer, name='observer.method', value=None):
        """
        Raise `SwitchRefused` if `switch` would refuse `observer` now; change nothing.

        The running observer must have folded in its ``dwell`` samples.
        """
        old = self.observer
        wait = old.dwell - self.folded_since_switch
        if wait > 0:
            raise SwitchRefused(
                name, observer.method if value is None else value,
                f'a change only after the running {old.method} observer has folded in '
                f'{old.dwell} samples (its error map needs that many to contract the error '
                f'by half; it has folded in {self.folded_since_switch}): try again in {wait} '
                f'samples ({wait * old.dt:.3g} s at the nominal rate)')

    # -- intake ------------------------------------------------------------
    def add_output(self, stamp_ns, y, now_ns, wall_s=None):
        """
        Queue an output sample ``y`` stamped `stamp_ns`.

        Parameters
        ----------
        stamp_ns : int
            Sample time (ns).
        y : ndarray, shape (r,)
            Finite values (checked by the caller).
        now_ns : int
            Current clock time (ns).
        wall_s : float, optional
            Current wall time (s, monotonic), for `stale`.

        Raises
        ------
        SampleRejected
            ``future``, ``old`` or ``duplicate``; nothing is queued.

        """
        self._check_stamp(stamp_ns, now_ns)
        if self.last_output_ns is not None and stamp_ns <= self.last_output_ns:
            kind = 'duplicate' if stamp_ns == self.last_output_ns else 'old'
            raise SampleRejected(kind, f'stamp {stamp_ns / NS:.9f} s is not after the last '
                                 f'processed sample {self.last_output_ns / NS:.9f} s')
        if self.time_ns is not None and stamp_ns < self.time_ns:
            raise SampleRejected('old', f'stamp {stamp_ns / NS:.9f} s is before the estimate '
                                 f'time {self.time_ns / NS:.9f} s (propagated open loop '
                                 'while stale)')
        self._push(self._outputs, 'outputs',
                   (stamp_ns, next(self._seq), np.array(y, dtype=float), now_ns))
        self.last_arrival_ns = now_ns
        if wall_s is not None:
            self.last_arrival_wall = wall_s

    def add_input(self, stamp_ns, u, now_ns):
        """
        Queue an input ``u`` that holds from `stamp_ns` to the next input.

        An input older than the estimate time can no longer be applied in the
        past; it is applied from the estimate time on and reported as ``late``.

        Raises
        ------
        SampleRejected
            ``future`` (nothing queued) or ``late`` (applied from now on).

        """
        self._check_stamp(stamp_ns, now_ns)
        u = np.array(u, dtype=float)
        if self.latest_input_ns is None or stamp_ns > self.latest_input_ns:
            self.latest_input_ns = stamp_ns
        if self.time_ns is not None and stamp_ns < self.time_ns:
            if not self._inputs:
                self.u_held = u
            raise SampleRejected('late', f'input stamped {stamp_ns / NS:.9f} s arrived after '
                                 f'the estimate reached {self.time_ns / NS:.9f} s')
        self._push(self._inputs, 'inputs', (stamp_ns, next(self._seq), u, now_ns))

    def _push(self, queue, name, entry):
        if len(queue) >= self.queue_limit:
            heapq.heappop(queue)                 # the oldest stamp goes
            self.dropped[name] += 1
        heapq.heappush(queue, entry)

    def _check_stamp(self, stamp_ns, now_ns):
        if stamp_ns > now_ns + self.max_future_ns:
            raise SampleRejected('future', f'stamp {stamp_ns / NS:.9f} s is more than '
                                 f'{self.max_future_ns / NS:g} s after now ({now_ns / NS:.9f} s)')

    @property
    def pending(self):
        """Return the number of queued samples (outputs and inputs)."""
        return len(self._outputs) + len(self._inputs)

    @property
    def queue_lengths(self):
        """Return ``{'outputs': n, 'inputs': n}``, the length of each queue."""
        return {'outputs': len(self._outputs), 'inputs': len(self._inputs)}

    # -- processing ----------------------------------------------------------
    def advance(self, now_ns, wall_s=None):
        """
        Fold in every queued sample due by ``now - reorder_window``, in stamp order.

        While stale (`stale`), due inputs are consumed by open-loop
        propagation, so that no backlog waits for outputs that do not come.

        Parameters
        ----------
        now_ns : int
            Current clock time (ns).
        wall_s : float, optional
            Current wall time (s, monotonic), for `stale`.

        Returns
        -------
        list of (int, ndarray)
            ``(stamp_ns, innovation)`` for each output folded in, where the
            innovation is ``y - C1 xibar`` before the correction.

        """
        self._drop_aged(now_ns)
        cutoff = now_ns - self.reorder_window_ns
        done = self._fold_due(cutoff, now_ns)
        if self._inputs and self._inputs[0][0] <= cutoff and self.stale(now_ns, wall_s):
            self._consume_inputs_open_loop(cutoff)
        self._check_finite(now_ns)
        return done

    def _covered(self, stamp, arrived, now_ns):
        """Whether the output at `stamp` may be folded in now (inputs cover it, or waited)."""
        if self.latest_input_ns is None or self.latest_input_ns >= stamp:
            return True
        if now_ns - arrived < self.input_wait_ns:
            return False                 # wait for the inputs up to this stamp
        self.input_gaps += 1
        return True

    def _fold_due(self, cutoff, now_ns, in_order_ns=None):
        """
        Fold in the queued outputs stamped by `cutoff`, in stamp order.

        With `in_order_ns` (``publish: sample``) an output is taken only if it
        follows the last one folded in by at most that many ns (the next
        sample, not one after a gap that a late sample may still fill); 0:
        any spacing is in order.

        Every sample takes the same calls, ``fold_in`` then (at the next
        sample) ``propagate``, whatever the batching, and nothing here
        settles a pending correction (`ModalObserver.estimate`): the result
        does not depend on when samples arrive, bit for bit, and a nominal
        sample followed by the next one a period later, the input held,
        runs the fused step (correction and flow in one product).
        """
        done = []
        obs = self.observer
        outputs = self._outputs
        latest = self.latest_input_ns        # (no input arrives in here)
        while outputs and outputs[0][0] <= cutoff:
            head, _, _, arrived = outputs[0]
            if in_order_ns and self.last_output_ns is not None \
                    and head - self.last_output_ns > in_order_ns:
                break
            if not (latest is None or latest >= head) \
                    and not self._covered(head, arrived, now_ns):
                break
            stamp, _, y, _ = heapq.heappop(outputs)
            if self.last_output_ns is not None and stamp <= self.last_output_ns:
                self.skipped_duplicates += 1     # queued twice before either was processed
                continue
            self._advance_inputs_to(stamp)
            done.append((stamp, obs.fold_in(y)))
            if self.last_output_ns is not None:
                self.spacing_ns = stamp - self.last_output_ns
            self.last_output_ns = stamp
            self.processed += 1
            self.folded_since_switch += 1
        return done

    def take_arrivals(self, now_ns, wall_s=None):
        """
        ``publish: sample``: fold in the outputs that are in order now and say what to publish.

        Called after each `add_output` and `add_input`.  An output is folded
        in at once, without waiting for the reorder window, when it is stamped
        by `now_ns`, the inputs cover its stamp and it is the next sample (at
        most 1.5 times the last spacing of the samples after the last one
        folded in, or one of the first two);
        one after a gap waits for the window (a late sample may still fill
        the gap), like one the inputs do not cover yet (up to
        ``input_wait``), and is then taken by `tick`.  A non-finite
        estimate is reset here (as by `tick`), before it is published.

        Returns
        -------
        Tick or None
            None when nothing was folded in (or ``publish`` is ``timer``).

        """
        if self.publish != 'sample' or not self._outputs:
            return None
        done = self._fold_due(now_ns, now_ns, 3 * self.spacing_ns // 2)
        if not done:
            return None
        self._check_finite(now_ns)          # (no tick may follow soon: `pacing`)
        events = self._fault_events(now_ns)
        return Tick(self._estimate_now(now_ns), done, events)

    def tick(self, now_ns, wall_s=None):
        """
        Run the fixed-rate update: fold in what is due, say what to publish and log.

        Rules (docs/ros_nodes.md): the clock going back (`now_ns`
        before the last tick: simulation restarted, bag looped) resets the
        estimator (event ``time_jump``).  When outputs were folded in, the
        estimate is published: ``corrected`` at the last stamp folded in, or
        ``predicted`` to `now_ns` with ``predict_to_current_time``.
        Otherwise, when stale (`stale`) or when an output has waited for the
        inputs longer than the sensor timeout, and some output was folded in
        before: ``open_loop`` (the open-loop prediction at `now_ns`,
        ``stale_behavior: predict``) or ``held`` (the last estimate at its
        stamp, ``hold``).  Else nothing is published.

        Parameters
        ----------
        now_ns, wall_s : int, float
            As for `advance` (the clock in ns; wall time in s, optional).

        Returns
        -------
        Tick

        """
        events = []
        if self._last_now_ns is not None and now_ns < self._last_now_ns:
            events.append(('time_jump', self.time_jumped_back(now_ns, wall_s)))
        self._last_now_ns = now_ns
        done = self.advance(now_ns, wall_s)
        events += self._fault_events(now_ns)
        stale, change = self.update_stale(now_ns, wall_s)
        if change:
            events.append(change)
        if done:
            estimate = self._estimate_now(now_ns)
        elif (stale or self.waiting_for_inputs(now_ns)) and self.time_ns is not None:
            obs = self.observer
            if self.stale_behavior == 'predict':
                xi, eta = self.predict(now_ns)
                estimate = Estimate(now_ns, xi, eta, 'open_loop')
            else:
                estimate = Estimate(self.time_ns, *obs.estimate(), 'held')
        else:
            estimate = None
        return Tick(estimate, done, events)

    def _estimate_now(self, now_ns):
        """Return the estimate after outputs were folded in: corrected, or predicted to now."""
        if self.predict_to_current_time:
            xi, eta = self.predict(now_ns)
            return Estimate(now_ns, xi, eta, 'predicted')
        return Estimate(self.time_ns, *self.observer.estimate(), 'corrected')

    def _fault_events(self, now_ns):
        events = []
        if self.nonfinite_resets != self._seen_nonfinite:
            self._seen_nonfinite = self.nonfinite_resets
            events.append(('nonfinite', 'the estimate became non-finite: reset to the initial '
                           f'guess ({self.nonfinite_resets} such resets)'))
        dropped = sum(self.dropped.values())
        if dropped != self._seen_dropped:
            self._seen_dropped = dropped
            events.append(('dropped', f'queue bound reached: dropped {self.dropped} so far '
                           f'(queues {self.queue_lengths}, limit {self.queue_limit} entries, '
                           f'{self.queue_age_ns / NS:g} s)'))
        return events

    def stale_action(self):
        """Name what is published while stale: ``open-loop prediction`` or ``held estimate``."""
        return 'open-loop prediction' if self.stale_behavior == 'predict' else 'held estimate'

    def update_stale(self, now_ns, wall_s=None):
        """
        Return ``(stale, event)``: `stale` now, and ``(kind, text)`` if that changed, else None.

        ``stale`` is logged only once some output was folded in (before that
        nothing is published anyway); ``flowing`` when outputs come back
        after a ``stale`` that was logged (not on the first sample: nothing
        had flowed before it).
        """
        stale = self.stale(now_ns, wall_s)
        event = None
        if stale and self.stale_since is None:
            self.stale_since = now_ns
            if self.time_ns is not None:
                event = ('stale', f'no output sample for more than '
                         f'{self.sensor_timeout_ns / NS:g} s: stale, publishing the '
                         + self.stale_action())
            self._stale_logged = event is not None
        elif not stale and self.stale_since is not None:
            self.stale_since = None
            if self._stale_logged:
                event = ('flowing', 'outputs flowing again')
        return stale, event

    def waiting_for_inputs(self, now_ns):
        """Whether an output has waited for the inputs longer than the sensor timeout."""
        since = self.waiting_since()
        return since is not None and now_ns - since > self.sensor_timeout_ns

    def time_jumped_back(self, now_ns, wall_s=None):
        """
        Reset after the clock went back to `now_ns`; return the log line.

        Counted in ``reset_count``; ``last_reset`` keeps a short account.
        """
        last = self._last_now_ns if self._last_now_ns is not None else now_ns
        self.reset_count += 1
        self.last_reset_wall = time.monotonic() if wall_s is None else wall_s
        self.last_reset = (f'time jumped back from {last / NS:.3f} s to {now_ns / NS:.3f} s: '
                           'estimate reset')
        self.reset()
        self._last_now_ns = None
        return (f'time jumped back from {last / NS:.6f} s to {now_ns / NS:.6f} s '
                '(simulation restarted or bag looped): estimate reset to the initial guess')

    @property
    def last_now_ns(self):
        """Clock time of the last `tick` (None before the first and after a reset)."""
        return self._last_now_ns

    def _consume_inputs_open_loop(self, cutoff):
        """Apply the inputs due by `cutoff` (not past a queued output) open loop."""
        if self._outputs:
            cutoff = min(cutoff, self._outputs[0][0])
        while self._inputs and self._inputs[0][0] <= cutoff:
            # (the second smallest stamp of a heap is at index 1 or 2)
            if self.time_ns is None and (len(self._inputs) < 2
                                         or min(self._inputs[1:3])[0] > cutoff):
                break     # before any output: the newest due input stays for the first one
            t_u, _, u, _ = heapq.heappop(self._inputs)
            if self.time_ns is not None:
                self._propagate_to(max(t_u, self.time_ns))
            self.u_held = u
            self.open_loop_inputs += 1

    def _drop_aged(self, now_ns):
        """Drop queue heads (oldest stamps) that have waited too long (by arrival)."""
        # (the per-call test: nothing that arrived within queue_age can be too old)
        recent = now_ns - self.queue_age_ns
        if not ((self._outputs and self._outputs[0][3] < recent)
                or (self._inputs and self._inputs[0][3] < recent)):
            return
        longest = max(self.queue_age_ns, self.reorder_window_ns + self.max_future_ns
                      + self.input_wait_ns + NS)
        for queue, name in ((self._outputs, 'outputs'), (self._inputs, 'inputs')):
            while queue and now_ns - queue[0][3] > longest:
                heapq.heappop(queue)
                self.dropped[name] += 1

    def _check_finite(self, now_ns):
        obs = self.observer
        xi, eta = obs.estimate()
        if math.isfinite(np.dot(xi, xi) + np.dot(eta, eta)):
            return
        obs.reset()
        self.nonfinite_resets += 1
        self.last_nonfinite_ns = now_ns

    def _advance_inputs_to(self, stamp):
        """Propagate the estimate to `stamp`, switching inputs at their stamps."""
        if self.time_ns is None:
            self.time_ns = stamp
        inputs = self._inputs
        while inputs and inputs[0][0] <= stamp:
            t_u, _, u, _ = heapq.heappop(inputs)
            if t_u > self.time_ns:           # (`_propagate_to`, inlined: the hot path)
                self.observer.propagate((t_u - self.time_ns) / NS, self.u_held)
                self.time_ns = t_u
            self.u_held = u
        if stamp > self.time_ns:
            self.observer.propagate((stamp - self.time_ns) / NS, self.u_held)
            self.time_ns = stamp

    def _propagate_to(self, t_ns):
        if t_ns > self.time_ns:
            self.observer.propagate((t_ns - self.time_ns) / NS, self.u_held)
            self.time_ns = t_ns

    def predict(self, t_ns):
        """
        Open-loop prediction ``(xibar, etabar)`` at `t_ns`, leaving the state untouched.

        Uses the input in force now; queued inputs before `t_ns` are not
        applied (the prediction is the estimate the observer would reach if
        no further sample arrived).
        """
        obs = self.observer
        if self.time_ns is None or t_ns <= self.time_ns:
            xi, eta = obs.estimate()
            return xi.copy(), eta.copy()
        return obs.predict((t_ns - self.time_ns) / NS, self.u_held)

    @property
    def next_output(self):
        """Return ``(stamp_ns, arrival_ns)`` of the next queued output, or None."""
        if not self._outputs:
            return None
        stamp, _, _, arrived = self._outputs[0]
        return stamp, arrived

    def waiting_since(self):
        """Arrival time (ns) of the oldest output held back for inputs, or None."""
        if not self._outputs or self.latest_input_ns is None:
            return None
        head, _, _, arrived = self._outputs[0]
        return arrived if self.latest_input_ns < head else None

    def stale(self, now_ns, wall_s=None, timeout=None):
        """
        Tell whether no output has arrived for longer than the sensor timeout.

        Parameters
        ----------
        now_ns : int
            Current clock time (ns).
        wall_s : float, optional
            Current wall time (s, monotonic): also stale when no output has
            arrived for ``max(timeout, WALL_STALE_MIN)`` of wall time (or
            ``wall_timeout``, `configure`): a clock that stopped does not
            make old samples fresh (see `WALL_STALE_MIN` for the floor).
        timeout : float, optional
            Seconds; ``sensor_timeout`` by default.

        """
        timeout_ns = self.sensor_timeout_ns if timeout is None else timeout * NS
        if self.last_arrival_ns is None:
            return True
        if now_ns - self.last_arrival_ns > timeout_ns:
            return True
        if wall_s is not None and self.last_arrival_wall is not None:
            wall_timeout = (max(timeout_ns / NS, WALL_STALE_MIN) if self.wall_timeout is None
                            else self.wall_timeout)
            return wall_s - self.last_arrival_wall > wall_timeout
        return False
