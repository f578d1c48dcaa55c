"""
A whole recording folded in at once: `StampRunner.run_at_stamps`.

The one-pass path of `beam_observer.recorded.replay` with ``clock='stamp'``:
the same observer calls, in the same order and with the same arguments, as
`beam_observer.core.estimator.StreamingEstimator` makes sample by sample,
without the per-sample queue work.  A mixin of `StreamingEstimator` (it reads
and leaves the estimator's state).
"""

import math
from typing import NamedTuple

from beam_observer.core.observer_base import three_call_stepper
from beam_observer.core.units import NS
import numpy as np


class StampRun(NamedTuple):
    """
    What `StreamingEstimator.run_at_stamps` folded in: one row per output, in stamp order.

    ``stamps`` (int64 ns) of the outputs, ``fold_ns`` the clock time each
    was folded in at (its stamp plus the reorder window), ``innovations``
    ``y - C1 xibar`` before each correction (arrays of length r), ``states``
    ``(xibar, etabar)`` after it (shape ``(n, 2N)``, the estimate the node
    publishes as ``corrected``).
    """

    stamps: np.ndarray
    fold_ns: np.ndarray
    innovations: list
    states: np.ndarray


class StampRunner:
    """`run_at_stamps` for `beam_observer.core.estimator.StreamingEstimator`."""

    def run_at_stamps(self, out_stamps, ys, in_stamps, us, progress=None):
        """
        Fold in a recording whose samples arrive at their own stamps, in one pass.

        Computes what `add_input` and `add_output` with ``now`` = each
        sample's stamp (in stamp order, inputs before outputs of the same
        stamp), and `advance` at ``q + reorder_window`` for each output ``q``
        (before the first sample stamped at or after that arrives, or after
        the last one) compute: the same observer calls with the same
        arguments, in the same order, so the same estimates bit for bit, and
        the same state and counters afterwards (the inputs stamped after the
        last output stay queued), without the per-sample queue work.  This is
        `beam_observer.recorded.replay` with ``clock='stamp'``.

        Only a regular run takes this path; for anything else it returns
        None and changes nothing, and the caller feeds the samples one by
        one: the estimator not fresh (`reset`), no output, stamps not
        strictly increasing per stream, outputs or inputs not finite or not
        of the model's lengths (checked here on the blocks, once; the
        per-sample path then counts them), a reorder window longer than the
        sensor timeout (stale between folds), an output the inputs do not
        cover when it is due (an input wait or gap), a queue that would
        reach its bound by count or age.

        Parameters
        ----------
        out_stamps : array_like of int, shape (n,)
            Output stamps (ns), increasing.
        ys : ndarray, shape (n, r)
            The outputs (finite, else None).
        in_stamps : array_like of int, shape (m,)
            Input stamps (ns), increasing.
        us : ndarray, shape (m, k)
            The inputs (finite, else None).
        progress : callable, optional
            ``progress(fraction)`` of the outputs folded in, 50 times a run.

        Returns
        -------
        StampRun or None

        """
        out = np.asarray(out_stamps, dtype=np.int64)
        ins = np.asarray(in_stamps, dtype=np.int64)
        n, m = len(out), len(ins)
        if (n == 0 or self._outputs or self._inputs or self.time_ns is not None
                or self.last_output_ns is not None or self.latest_input_ns is not None
                or np.any(np.diff(out) <= 0) or np.any(np.diff(ins) <= 0)):
            return None
        rw = self.reorder_window_ns
        if rw > self.sensor_timeout_ns:
            return None
        limit = self.queue_limit
        longest = max(self.queue_age_ns, rw + self.max_future_ns + self.input_wait_ns + NS)
        upto = np.searchsorted(ins, out, 'right')          # inputs stamped at or before q_k
        k_all = np.arange(n)
        # samples arrived when output k is folded in: stamped before q_k + rw (rw > 0), or up
        # to output k itself (rw = 0: folded as soon as it arrives)
        if rw:
            in_before = np.searchsorted(ins, out + rw, 'left')
            folded_before_out = np.searchsorted(out + rw, out, 'right')
        else:
            in_before = upto
            folded_before_out = k_all
        # coverage (`_covered`): no input yet, or one stamped at or after q_k
        if m and np.any((in_before > 0) & (ins[np.maximum(in_before - 1, 0)] < out)):
            return None
        # queue bounds by count, before each push (`_push`)
        if n and np.max(k_all - folded_before_out) >= limit:
            return None
        if m:
            folded = (np.searchsorted(out + rw, ins, 'right') if rw
                      else np.searchsorted(out, ins, 'left'))
            consumed = np.where(folded > 0, upto[np.maximum(folded - 1, 0)], 0)
            if np.max(np.arange(m) - consumed) >= limit:
                return None
            # by age (`_drop_aged`) at each fold: the oldest queued input, if it has arrived
            head = np.concatenate([[0], upto[:-1]])
            there = head < in_before
            if np.any(there & (out + rw - ins[np.minimum(head, m - 1)] > longest)):
                return None
        # the lengths and values (`add_output`, `add_input`; the observer's checks in its calls)
        ys, us = np.asarray(ys, dtype=float), np.asarray(us, dtype=float)
        system = self.observer.system
        if (ys.shape != (n, system.n_outputs) or not np.all(np.isfinite(ys))
                or (m and (us.shape != (m, system.n_inputs) or not np.all(np.isfinite(us))))):
            return None
        return self._run_checked(out, ys, ins, us, upto, progress)

    def _run_checked(self, out, ys, ins, us, upto, progress=None):
        """Make the observer calls of `run_at_stamps` (its conditions hold)."""
        obs = self.observer
        n, n_modes = len(out), obs.system.n_modes
        innovations = np.empty((n, ys.shape[1]))
        estimates = np.empty((n, n_modes), dtype=complex)      # xibar + i etabar
        make = getattr(obs, 'stamp_stepper', None)
        step = (make(innovations, estimates) if make is not None
                else three_call_stepper(obs, innovations, estimates))
        propagate, estimate = obs.propagate, obs.estimate
        dot, isfinite = np.dot, math.isfinite
        rw = self.reorder_window_ns
        outs, in_list, upto_list = out.tolist(), ins.tolist(), upto.tolist()
        # the usual output (`kinds` 1 and 2): the last one folded in at the stamp before, and
        # no input (1) or one stamped with it (2) since, so that the per-sample path makes one
        # propagation over the stamp difference with the input held, then the fold
        new = np.diff(upto)
        kinds = np.zeros(n, dtype=np.int64)
        if n > 1:
            at_q = (new == 1) & (ins[np.maximum(upto[1:] - 1, 0)] == out[1:]) if len(ins) \
                else np.zeros(n - 1, dtype=bool)
            kinds[1:] = np.where(new == 0, 1, np.where(at_q, 2, 0))
        taus = [0.0, *(np.diff(out) / NS).tolist()]     # (q - t) / NS, the same division
        u = self.u_held
        i = 0
        every = max(1, n // 50)
        mark = every if progress is not None else n
        for k, (kind, tau, y) in enumerate(zip(kinds.tolist(), taus, ys)):
            if k == mark:
                progress(k / n)
                mark += every
            if kind:
                s = step(tau, u, y, k)
                if kind == 2:
                    u = us[i]
                    i += 1
            else:
                q = outs[k]
                hi = upto_list[k]
                if k == 0:                   # the first output: the inputs before it only held
                    if hi:
                        u, i = us[hi - 1], hi
                else:
                    time_ns = outs[k - 1]
                    while i < hi:            # `_advance_inputs_to`
                        t_u = in_list[i]
                        if t_u > time_ns:
                            propagate((t_u - time_ns) / NS, u)
                            time_ns = t_u
                        u = us[i]
                        i += 1
                    if q > time_ns:
                        propagate((q - time_ns) / NS, u)
                s = step(0.0, None, y, k)
            # `_check_finite`: a sum of squares below 1e300 implies its test passes (both
            # halves are smaller still); only otherwise is that test itself run
            if not s < 1e300:
                xi, eta = estimate()
                if not isfinite(dot(xi, xi) + dot(eta, eta)):
                    obs.reset()
                    self.nonfinite_resets += 1
                    self.last_nonfinite_ns = outs[k] + rw
                    estimates.real[k], estimates.imag[k] = estimate()
        states = np.empty((n, 2 * n_modes))
        states[:, :n_modes] = estimates.real
        states[:, n_modes:] = estimates.imag
        time_ns = outs[-1]
        # the state the per-sample path leaves: inputs after the last output still queued
        self.time_ns = time_ns
        self.u_held = u
        self.last_output_ns = self.last_arrival_ns = outs[-1]
        if n > 1:
            self.spacing_ns = outs[-1] - outs[-2]
        self.processed += n
        self.folded_since_switch += n
        if len(in_list):
            self.latest_input_ns = in_list[-1]
            self._inputs = [(t, next(self._seq), us[j].copy(), t)
                            for j, t in enumerate(in_list[i:], i)]
        return StampRun(out, out + rw, list(innovations), states)
