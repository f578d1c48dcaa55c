"""
Stamp-ordered processing of streamed samples around an `Observer`.

The observer node delivers samples as they arrive; this class folds them into
the observer in stamp order, never arrival order, so the estimate does not
depend on transport latency.  It knows nothing of ROS: stamps are integer
nanoseconds and ``now`` is passed in, as robot_localization's filter core
takes injected time, so it is tested without any middleware.

Rules (see README, "Observer node"):

- Outputs ``y`` and inputs ``u`` wait in queues until ``now - reorder_window``
  has passed their stamp, so samples that arrive late by less than the window
  are still used in order.
- The input holds from its stamp until the next input (zero-order hold).
- An output is folded in only once the input stream covers its stamp (an
  input stamped at or after it has arrived), so the estimate is never
  propagated with a stale input; after ``input_wait`` it proceeds with the
  held input and counts an input gap.  Without any input stream it does not
  wait.
- An output stamped at or before the last folded-in output is dropped
  (``old`` or ``duplicate``): there is no rewind.
- An output stamped more than ``max_future`` after ``now`` is rejected
  (``future``); one within it waits until due.
- Between samples the estimate is propagated exactly: by the flow of ``A``
  after the sample was folded in by ``correct`` (``sampled``, ``kalman``), or
  by the continuous observer with the last output held (``zoh``).  `predict`
  gives the open-loop prediction at any later time without changing the
  state.
"""

import heapq
import itertools

from beam_observer.model.flow import advance_once
import numpy as np

NS = 1_000_000_000


class SampleRejected(ValueError):
    """A sample that is not used, with a short ``reason`` for counting."""

    def __init__(self, reason, detail):
        self.reason = reason
        super().__init__(f'{reason}: {detail}')


class StreamingEstimator:
    """
    Feed an observer from streams of stamped samples.

    Parameters
    ----------
    observer : Observer
        The model observer (its ``dt`` is the injection weight ``h``).
    reorder_window : float
        Seconds a sample waits before it is folded in (``>= 0``).
    max_future : float
        Seconds ahead of ``now`` beyond which a sample is rejected.
    input_wait : float
        Seconds (from its arrival) an output waits for the input stream to
        cover its stamp (``0``: never wait).

    """

    def __init__(self, observer, reorder_window=0.0, max_future=0.5, input_wait=0.5):
        self.observer = observer
        self.reorder_window_ns = int(round(reorder_window * NS))
        self.max_future_ns = int(round(max_future * NS))
        self.input_wait_ns = int(round(input_wait * NS))
        self._seq = itertools.count()
        n_inputs = observer.system.n_inputs
        self._zero_u = np.zeros(n_inputs)
        self.reset()

    def reset(self):
        """Forget all samples and return the observer to its initial guess."""
        self.observer.reset()
        self._outputs = []
        self._inputs = []
        self.time_ns = None              # time of the estimate
        self.last_output_ns = None       # stamp of the last folded-in output
        self.last_arrival_ns = None      # clock time the last output arrived
        self.u_held = self._zero_u.copy()
        self.y_held = None               # zoh only: the output held since the last sample
        self.processed = 0
        self.skipped_duplicates = 0
        self.latest_input_ns = None      # newest input stamp received
        self.input_gaps = 0              # outputs folded in without input coverage

    # -- intake ------------------------------------------------------------
    def add_output(self, stamp_ns, y, now_ns):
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
        heapq.heappush(self._outputs, (stamp_ns, next(self._seq), np.array(y, dtype=float),
                                       now_ns))
        self.last_arrival_ns = now_ns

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
        heapq.heappush(self._inputs, (stamp_ns, next(self._seq), u))

    def _check_stamp(self, stamp_ns, now_ns):
        if stamp_ns > now_ns + self.max_future_ns:
            raise SampleRejected('future', f'stamp {stamp_ns / NS:.9f} s is more than '
                                 f'{self.max_future_ns / NS:g} s after now ({now_ns / NS:.9f} s)')

    @property
    def pending(self):
        """Return the number of queued outputs."""
        return len(self._outputs)

    # -- processing ----------------------------------------------------------
    def advance(self, now_ns):
        """
        Fold in every queued sample due by ``now - reorder_window``, in stamp order.

        Parameters
        ----------
        now_ns : int
            Current clock time (ns).

        Returns
        -------
        list of (int, ndarray)
            ``(stamp_ns, innovation)`` for each output folded in, where the
            innovation is ``y - C1 xibar`` before the correction.

        """
        cutoff = now_ns - self.reorder_window_ns
        done = []
        obs = self.observer
        while self._outputs and self._outputs[0][0] <= cutoff:
            head, _, _, arrived = self._outputs[0]
            if self.latest_input_ns is not None and self.latest_input_ns < head:
                if now_ns - arrived < self.input_wait_ns:
                    break                 # wait for the inputs up to this stamp
                self.input_gaps += 1
            stamp, _, y, _ = heapq.heappop(self._outputs)
            if self.last_output_ns is not None and stamp <= self.last_output_ns:
                self.skipped_duplicates += 1     # queued twice before either was processed
                continue
            self._advance_inputs_to(stamp)
            innovation = obs.innovation(y)
            if obs.method == 'zoh':
                self.y_held = y          # injected continuously until the next sample
            else:
                obs.correct(y)
            self.last_output_ns = stamp
            self.processed += 1
            done.append((stamp, innovation))
        return done

    def _advance_inputs_to(self, stamp):
        """Propagate the estimate to `stamp`, switching inputs at their stamps."""
        if self.time_ns is None:
            self.time_ns = stamp
        while self._inputs and self._inputs[0][0] <= stamp:
            t_u, _, u = heapq.heappop(self._inputs)
            self._propagate_to(max(t_u, self.time_ns))
            self.u_held = u
        self._propagate_to(stamp)

    def _propagate_to(self, t_ns):
        if t_ns > self.time_ns:
            tau = (t_ns - self.time_ns) / NS
            if self.y_held is not None:
                self.observer.step(self.y_held, self.u_held, tau)     # zoh
            else:
                self.observer.propagate(tau, self.u_held)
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
            return obs.xi.copy(), obs.eta.copy()
        # a step length used once (the time since the last sample): no ModalFlow built
        w = obs.xi + 1j * obs.eta
        advance_once(w, obs.system.omega, obs.system.b1, (t_ns - self.time_ns) / NS,
                     self.u_held)
        return w.real.copy(), w.imag.copy()

    def waiting_since(self):
        """Arrival time (ns) of the oldest output held back for inputs, or None."""
        if not self._outputs or self.latest_input_ns is None:
            return None
        head, _, _, arrived = self._outputs[0]
        return arrived if self.latest_input_ns < head else None

    def stale(self, now_ns, timeout):
        """Tell whether no output has arrived for longer than `timeout` seconds."""
        if self.last_arrival_ns is None:
            return True
        return now_ns - self.last_arrival_ns > timeout * NS
