"""
What the three observers share: the interface the estimator drives and its one implementation.

`ObserverInterface` (names in `OBSERVER_INTERFACE`) is what
`beam_observer.core.estimator.StreamingEstimator` calls, whatever the
method: ``reset``, ``innovation(y)``, ``fold_in(y)`` (``sampled``,
``kalman``: the correction; ``zoh``: hold ``y``), ``propagate(tau, u)``
(between samples: the exact flow of ``A``; ``zoh``: the continuous observer
with the held output, for at most one nominal period after the sample, then
open loop), ``predict(tau, u)`` (the open-loop prediction, state
untouched), ``set_gains``/``prepare_gains`` (validated by every method, used
where it applies: not by ``kalman``), and ``dwell``: the number of samples a
method must fold in before a switch away from it is safe (0 for ``sampled``
and ``zoh``, whose error maps are non-expansive in the Euclidean modal norm).

`ModalObserver` implements it once for the Luenberger observer
(`beam_observer.core.observer.Observer`) and the Kalman filter
(`beam_observer.core.kalman.KalmanObserver`): the estimate, validation, the
exact flow through one step-length cache, the correction, the fused nominal
step.  `ModalObserver.stamp_stepper` gives the one-pass replay
``propagate``, ``fold_in`` and ``estimate`` as one call per sample, the same
arithmetic (so the same bits) without re-checking what the replay checked on
whole blocks.  `beam_observer.core.observers.build_observer` makes any of
them from plain arguments.

The estimate is stored as one complex vector ``w = xibar + i etabar`` (the
attributes ``xi`` and ``eta`` are views of its real and imaginary parts), so
that the exact flow is a single vectorised product per step
(`ModalFlow.advance`).  A ``sampled`` step is then a handful of numpy calls
whatever ``N``: validation, ``C1 xibar``, ``K (y - C1 xibar)``, the rotation
and the input response, with nothing allocated but the small results.
"""

import math
from typing import Callable, Optional, Protocol, runtime_checkable, Tuple

from beam_observer.core.errors import ParameterError
from beam_observer.core.flow import advance_once, check_damping_ratio, FlowCache, StepCache
import numpy as np

# What `core.estimator.StreamingEstimator` calls on every method (`ObserverInterface`).
OBSERVER_INTERFACE = ('reset', 'innovation', 'fold_in', 'propagate', 'predict', 'set_gains',
                      'prepare_gains', 'estimate', 'xi', 'eta', 'state', 'dwell', 'method', 'dt',
                      'system')


def predict_open_loop(w, system, tau, u, damping_ratio=0.0):
    """
    Return ``(xibar, etabar)`` advanced by the exact flow of ``A`` over `tau`, `w` untouched.

    Parameters
    ----------
    w : ndarray of complex128, shape (N,)
        ``xibar + i etabar``.
    system : ModalSystem
        The model.
    tau : float
        Step (s); ``<= 0`` returns the state as it is.
    u : ndarray, shape (k + 1,), optional
        Input held over the step.
    damping_ratio : float
        ``zeta`` of the model (``beam.damping_ratio``): the damped flow.

    """
    w = np.array(w, dtype=complex)
    if tau > 0:
        advance_once(w, system.omega, system.b1, tau, u, damping_ratio)
    return w.real.copy(), w.imag.copy()


def _finite_vector(v, shape, name):
    """Return `v` as floats; raise naming `name` unless it has `shape` and finite entries."""
    v = np.asarray(v, dtype=float)
    if v.shape != shape or not math.isfinite(np.dot(v, v)):
        if v.shape != shape or not np.all(np.isfinite(v)):
            raise ValueError(f'{name} must be {shape[0]} finite values, got {v!r}')
    return v


@runtime_checkable
class ObserverInterface(Protocol):
    """
    What `beam_observer.core.estimator.StreamingEstimator` calls, whatever the method.

    Implemented by `beam_observer.core.observer.Observer` (``sampled``, ``zoh``) and
    `beam_observer.core.kalman.KalmanObserver` through their common base
    `ModalObserver`; the names are listed in `OBSERVER_INTERFACE`.
    """

    method: str
    dt: float
    system: object
    dwell: int
    xi: np.ndarray
    eta: np.ndarray

    @property
    def state(self) -> np.ndarray:
        """``zbar = (xibar, etabar)``, a new array of length 2N."""

    def reset(self, initial_state: Optional[np.ndarray] = None) -> None:
        """Return the estimate to `initial_state` (default: the initial guess)."""

    def innovation(self, y: np.ndarray) -> np.ndarray:
        """``y - C1 xibar``, the output prediction error."""

    def fold_in(self, y: np.ndarray) -> np.ndarray:
        """Use the sample `y` taken at the estimate time; return its innovation."""

    def estimate(self) -> Tuple[np.ndarray, np.ndarray]:
        """``(xibar, etabar)`` with every sample folded in so far (may be views)."""

    def propagate(self, tau: float, u: Optional[np.ndarray] = None) -> None:
        """Advance the estimate by `tau` s with the input `u` held."""

    def predict(self, tau: float, u: Optional[np.ndarray] = None
                ) -> Tuple[np.ndarray, np.ndarray]:
        """Open-loop prediction ``(xibar, etabar)`` `tau` s ahead; the state is kept."""

    def set_gains(self, gains) -> None:
        """Apply new gains ``gamma_s`` where the method uses them (validated either way)."""

    def prepare_gains(self, gains) -> Callable[[], None]:
        """Validate `gains`, changing nothing; return the call that applies them (cannot fail)."""


def three_call_stepper(observer, innovations, estimates):
    """
    Return `ModalObserver.stamp_stepper`'s ``step`` made of the interface's three calls.

    For any `ObserverInterface`: ``propagate(tau, u)`` (``tau = 0``: none),
    ``fold_in(y)`` into ``innovations[k]``, `estimate` into ``estimates[k]``
    (``xibar + i etabar``); returns the estimate's sum of squares.

    Parameters
    ----------
    observer : ObserverInterface
        The observer.
    innovations, estimates : ndarray
        As in `ModalObserver.stamp_stepper`.

    """
    fold_in, propagate, estimate, dot = (observer.fold_in, observer.propagate,
                                         observer.estimate, np.dot)
    re, im = estimates.real, estimates.imag

    def step(tau, u, y, k):
        if tau:
            propagate(tau, u)
        innovations[k] = fold_in(y)
        xi, eta = estimate()
        re[k] = xi
        im[k] = eta
        return dot(xi, xi) + dot(eta, eta)
    return step


class ModalObserver:
    """
    What the three observers share: the estimate, validation, the exact flow, the steps.

    The estimate is one complex vector ``w = xibar + i etabar`` (`xi` and
    `eta` are views of its parts); the exact flow of ``A`` between samples
    (`propagate`) goes through one step-length cache (`FlowCache`), the
    correction gain for a step length other than ``dt`` through another
    (`StepCache`).  A subclass sets the nominal gain ``_k`` and the fused
    step matrix ``_fused`` (`ModalFlow.step_matrix`), and says how a gain
    enters the state (`_inject`) and how it is designed for another step
    length (`_design_gain`).

    The fused step in the estimator's path: ``fold_in(y)`` of a method that
    corrects (``sampled``, ``kalman``) computes the innovation ``d = y - C1
    xibar`` and keeps the correction ``K d`` pending; a ``propagate(dt, u)``
    that follows (the next sample one nominal period later, the input held)
    applies correction and flow as one fused product (`_step_nominal`, what
    the benchmark times, the same arithmetic as `step`).  Any other use
    settles the correction first (``xi``, ``eta``, `correct`, `step`, a
    propagation of another length, new gains), so every caller sees the
    corrected estimate; `estimate`, `state` and `predict` give it without
    settling (into a scratch buffer, computed once per sample).

    Parameters
    ----------
    system : ModalSystem
    dt : float
        Nominal step ``h`` (s): the sample period.
    initial_state : ndarray, shape (2N,), optional
        ``zbar(0) = (xibar, etabar)``; zero by default.
    damping_ratio : float
        ``zeta`` of the model (``beam.damping_ratio``, ``0 <= zeta < 1``):
        modal damping ``2 zeta omega_j`` on every model mode, so that ``A``
        is the damped ``A_d`` (``eta_j' = -omega_j xi_j - 2 zeta omega_j
        eta_j + ...``) and the exact flow `beam_observer.core.flow.DampedFlow`.
        0 (the default): the paper's lossless beam, the code path of
        `beam_observer.core.flow.ModalFlow` bit for bit.

    """

    method = ''
    dwell = 0       # samples to fold in before a switch away is safe (see the module docstring)

    def __init__(self, system, dt, initial_state=None, damping_ratio=0.0):
        if not (np.isfinite(dt) and dt > 0):
            raise ParameterError('dt', dt, 'a finite step > 0 s')
        self.system = system
        self.dt = float(dt)
        self.damping_ratio = check_damping_ratio(damping_ratio, 'damping_ratio')
        self._flows = FlowCache(system.omega, system.b1, damping_ratio=self.damping_ratio)
        self.flow = self._flows(self.dt)
        self._gains = StepCache(self._design_gain)
        self._c1 = system.c1
        self._y_shape = (system.n_outputs,)
        self._u_shape = (system.n_inputs,)
        n = self._n_modes = system.n_modes
        self._initial = np.zeros(2 * n) if initial_state is None \
            else np.array(initial_state, dtype=float)
        if self._initial.shape != (2 * n,) or not np.all(np.isfinite(self._initial)):
            raise ValueError(f'initial_state must be {2 * n} finite values')
        self._w = np.zeros(n, dtype=complex)
        self._xi, self._eta = self._w.real, self._w.imag
        self._w_flat = self._w.view(np.float64)
        # scratch [y - C1 xibar; u] of the fused step
        self._buf = np.zeros(system.n_outputs + system.n_inputs)
        self._buf_y = self._buf[:system.n_outputs]
        self._buf_u = self._buf[system.n_outputs:]
        self._fusable = True      # fold_in defers the correction for a fused propagate
        self._pending = False     # a correction K d (d in _buf_y) is pending
        self._w_est = np.zeros(n, dtype=complex)   # the corrected estimate while pending
        self._est_fresh = False

    # -- what a method provides -------------------------------------------------
    def _design_gain(self, weight):
        """Return the correction gain for samples `weight` s apart."""
        raise NotImplementedError

    def _inject(self, k, d, xi, eta):
        """Add the correction of gain `k` for the innovation `d` to ``(xi, eta)``."""
        raise NotImplementedError

    def _settle(self):
        """Apply a pending correction to the estimate."""
        self._pending = False
        self._inject(self._k, self._buf_y, self._xi, self._eta)

    def set_gains(self, gains):
        """Validate and apply new gains ``gamma_s`` where the method uses them (all-or-nothing)."""
        self.prepare_gains(gains)()

    def prepare_gains(self, gains):
        """
        Validate `gains` and build what they change, changing nothing yet.

        Returns
        -------
        callable
            Without arguments: installs what was built; it cannot fail (a
            parameter change applied after its validation, see
            `beam_observer.ros.params.set_parameters_callback`).

        Raises
        ------
        ParameterError
            Gains the method refuses.

        """
        raise NotImplementedError

    def _set_nominal(self, k, fused):
        """Install the nominal gain and fused step matrix; empty the gain cache."""
        if getattr(self, '_pending', False):
            self._settle()                 # a sample folded in keeps the gain it came with
        self._k, self._fused = k, fused
        self._gains.clear()
        self._gains.put(self.dt, k)

    # -- the estimate -------------------------------------------------------------
    def reset(self, initial_state=None):
        """Return the estimate to `initial_state` (default: the one given at construction)."""
        z0 = self._initial if initial_state is None else np.asarray(initial_state, dtype=float)
        n = self.system.n_modes
        if z0.shape != (2 * n,) or not np.all(np.isfinite(z0)):
            raise ValueError(f'initial_state must be {2 * n} finite values')
        self._pending = False
        self._xi[:] = z0[:n]
        self._eta[:] = z0[n:]

    def _settled(self):
        """Return ``(xi, eta)``, the estimate's own buffers, with a pending correction applied."""
        if self._pending:
            self._settle()
        return self._xi, self._eta

    def _assign(self, half, value):
        self._settled()[half][:] = value

    xi = property(lambda self: self._settled()[0], lambda self, v: self._assign(0, v),
                  doc='``xibar`` (length N): a writable view of the estimate; assigning '
                      'copies in.')
    eta = property(lambda self: self._settled()[1], lambda self, v: self._assign(1, v),
                   doc='``etabar`` (length N): a writable view of the estimate; assigning '
                       'copies in.')

    def estimate(self):
        """
        ``(xibar, etabar)`` with every sample folded in, the state left as it is.

        Views of the estimate, or (a correction pending) of a scratch buffer
        computed once per sample: use them before the next update.
        """
        if not self._pending:
            return self._xi, self._eta
        w = self._w_est
        if not self._est_fresh:
            w[:] = self._w
            self._inject(self._k, self._buf_y, w.real, w.imag)
            self._est_fresh = True
        return w.real, w.imag

    @property
    def state(self):
        """``zbar = (xibar, etabar)`` as a new array of length 2N."""
        return np.concatenate(self.estimate())

    # -- validation ---------------------------------------------------------------
    # On the hot path: a sum of squares is finite exactly when every entry is
    # (squares cannot cancel), one call instead of two; only if it is not (a
    # non-finite entry, or an overflow of the sum) is the full check run.
    def _valid_y(self, y):
        return _finite_vector(y, self._y_shape, 'y')

    def _valid_u(self, u):
        return None if u is None else _finite_vector(u, self._u_shape, 'u')

    # -- updates ------------------------------------------------------------------
    def innovation(self, y):
        """``y - C1 xibar``, the output prediction error."""
        return np.asarray(y, dtype=float) - np.dot(self._c1, self.xi)

    def correct(self, y, weight=None):
        """
        Fold in the sample `y` taken now with the method's gain.

        Parameters
        ----------
        y : ndarray, shape (r,)
            The sample.
        weight : float, optional
            The sample spacing ``h`` (s) the gain is designed for; the
            nominal ``dt`` by default (other values are designed once and
            cached).

        """
        y = self._valid_y(y)
        if weight is None or weight == self.dt:
            k = self._k
        else:
            if not (np.isfinite(weight) and weight > 0):
                raise ValueError(f'weight must be finite and > 0, got {weight!r}')
            k = self._gains(weight)
        xi = self.xi
        self._inject(k, y - np.dot(self._c1, xi), xi, self._eta)

    def fold_in(self, y):
        """
        Use the sample `y` taken now (the correction of `correct`); return ``y - C1 xibar``.

        The correction is kept pending for a fused `propagate` (class notes).
        """
        if self._pending:
            self._settle()
        if not self._fusable:
            d = self.innovation(y)
            self.correct(y)
            return d
        y = np.asarray(y, dtype=float)
        d = self._buf_y
        if y.shape != self._y_shape:
            self._valid_y(y)
        np.subtract(y, np.dot(self._c1, self._xi), out=d)
        if not math.isfinite(np.dot(d, d)):
            self._valid_y(y)       # raise with the culprit named; nothing is pending
        self._pending = True
        self._est_fresh = False
        return d.copy()

    def predict(self, tau, u=None):
        """Return the open-loop prediction ``(xibar, etabar)`` `tau` ahead; the state is kept."""
        u = self._valid_u(u)
        xi, eta = self.estimate()
        return predict_open_loop(xi + 1j * eta if self._pending else self._w, self.system, tau,
                                 u, self.damping_ratio)

    def _check_tau(self, tau):
        if not (math.isfinite(tau) and tau > 0):
            raise ValueError(f'tau must be finite and >= 0, got {tau!r}')

    def propagate(self, tau, u=None):
        """
        Advance by `tau` with `u` held: the exact flow of ``A`` (open loop).

        With a correction pending (`fold_in`) and ``tau == dt``: correction
        and flow in one fused product (`_step_nominal`).
        """
        if tau == 0:
            return
        self._check_tau(tau)
        if self._pending:
            if tau == self.dt:
                self._fused_propagate(u)
                return
            self._settle()
        self._flow(tau, self._valid_u(u))

    def _fused_propagate(self, u):
        """Run the second half of `_step_nominal`: ``d`` is in ``_buf_y`` (`fold_in`)."""
        self._advance_fused(u)     # a bad u raises: the correction stays pending
        self._pending = False

    def _advance_fused(self, u, y=None):
        """
        ``w <- R w + [R K, input response] [d; u]``, ``d`` already in ``_buf_y``.

        `u` and `d` are validated through one sum of squares of ``[d; u]``
        before the estimate is touched; `y` (the sample `d` came from, None
        if it was checked already) is named when it is the culprit.
        """
        buf = self._buf
        if u is None:
            self._buf_u.fill(0.0)
        else:
            u = np.asarray(u, dtype=float)
            if u.shape != self._u_shape:
                self._valid_u(u)
            self._buf_u[:] = u
        if not math.isfinite(np.dot(buf, buf)):
            if y is not None:
                self._valid_y(y)   # raise with the culprit named; the estimate is untouched
            self._valid_u(u)
        w = self._w
        if self.flow.conj is None:
            np.multiply(w, self.flow.phase, out=w)
        else:
            self.flow.rotate(w)                     # damped model: w <- a w + b conj(w)
        self._w_flat += np.dot(self._fused, buf)

    def _flow(self, tau, u):
        """Apply the exact flow over `tau` > 0 (`u` validated) through the step-length cache."""
        flow = self.flow if tau == self.dt else self._flows.get(tau)
        if flow is None:
            # A step length seen for the first time (stamps that jitter give a
            # new one per sample) is applied without building a ModalFlow; one
            # that comes back is cached.
            if not self._flows.seen_before(tau):
                advance_once(self._w, self.system.omega, self.system.b1, tau, u,
                             self.damping_ratio)
                return
            flow = self._flows(tau)
        flow.advance(self._w, u)

    def stamp_stepper(self, innovations, estimates):
        """
        Return ``step(tau, u, y, k)``: `propagate`, `fold_in` and `estimate` in one call.

        The step of the one-pass replay (`StreamingEstimator.run_at_stamps`):
        ``propagate(tau, u)`` (``tau = 0``: none), ``fold_in(y)`` with the
        innovation ``y - C1 xibar`` written into ``innovations[k]``, then
        `estimate` with ``xibar + i etabar`` written into ``estimates[k]``;
        it returns the sum of squares of the estimate (a prefilter of the
        finiteness test: below 1e300 it is finite).  The same arithmetic as
        the three calls, so the same bits (a correction pending from the last
        step and ``tau == dt``: the fused product of `propagate`), without
        the checks its caller made on whole blocks: `y` and `u` finite and
        of the model's lengths (`u` None: no input), ``tau >= 0``.  The
        gains in force when it is made are bound in: make a new one after
        `set_gains`.

        Parameters
        ----------
        innovations : ndarray, shape (n, r)
            Row ``k`` receives the innovation of step ``k``.
        estimates : ndarray of complex128, shape (n, N)
            Row ``k`` receives ``xibar + i etabar`` after step ``k``.

        """
        dt, w, w_flat, buf, buf_u, d = (self.dt, self._w, self._w_flat, self._buf,
                                        self._buf_u, self._buf_y)
        phase, fused, gain, c1, xi_w = self.flow.phase, self._fused, self._k, self._c1, self._xi
        conj, rotate = self.flow.conj, self.flow.rotate
        w_est = self._w_est
        est_re, est_im, est_flat = w_est.real, w_est.imag, w_est.view(np.float64)
        inject, propagate = self._inject, self.propagate
        add, multiply, subtract, dot = np.add, np.multiply, np.subtract, np.dot
        if not self._fusable:
            return three_call_stepper(self, innovations, estimates)

        def step(tau, u, y, k):
            if tau:
                if self._pending and tau == dt:         # `propagate` -> `_advance_fused`
                    if u is None:
                        buf_u.fill(0.0)
                    else:
                        buf_u[:] = u
                    if conj is None:
                        multiply(w, phase, out=w)
                    else:
                        rotate(w)
                    add(w_flat, dot(fused, buf), out=w_flat)
                    self._pending = False
                else:
                    propagate(tau, u)
            if self._pending:
                self._settle()
            subtract(y, dot(c1, xi_w), out=d)          # `fold_in`
            innovations[k] = d
            self._pending = True
            w_est[:] = w                                # `estimate`, computed once
            inject(gain, d, est_re, est_im)
            self._est_fresh = True
            estimates[k] = w_est
            return dot(est_flat, est_flat)
        return step

    def _step_nominal(self, y, u):
        """
        ``correct(y)`` then ``propagate(dt, u)``, fused (the hot path).

        With ``d = y - C1 xibar`` and the rotation ``R = exp(A dt)`` the step
        is ``w <- R w + [R K, input response] [d; u]``: one product with a
        precomputed ``2N x (r + k + 1)`` matrix (`ModalFlow.step_matrix`).
        Both vectors are validated through one sum of squares of ``[d; u]``
        before the estimate is touched.
        """
        if self._pending:
            self._settle()
        y = np.asarray(y, dtype=float)
        if y.shape != self._y_shape:
            self._valid_y(y)
        np.subtract(y, np.dot(self._c1, self._xi), out=self._buf_y)
        self._advance_fused(u, y)

    def step(self, y, u=None, tau=None):
        """Fold in `y` (taken now) and advance by `tau` (default ``dt``) with `u` held."""
        if tau is None or tau == self.dt:
            self._step_nominal(y, u)
            return
        y = self._valid_y(y)
        u = self._valid_u(u)
        tau = float(tau)
        if not (math.isfinite(tau) and tau >= 0):
            raise ValueError(f'tau must be finite and >= 0, got {tau!r}')
        self.correct(y)             # (settles a pending correction first)
        self.propagate(tau, u)
