"""
The Luenberger-type observer ``observer`` run on sampled data.

Continuous form (equation ``observer``)::

    zbar' = (A - F C) zbar + B u + F y,    F = C^T Gamma   (``obsmatr``)

Two discretisations, both exact between samples (``method``):

``sampled`` (default)
    The output injection by an implicit step of length ``h``, then the exact
    flow of ``A`` over the step with the input held::

        xibar <- xibar + h C1^T (I + h Gamma C1 C1^T)^{-1} Gamma (y - C1 xibar)
        zbar  <- exp(A h) zbar + (zero-order-hold response to u)

    so that the error obeys ``e_{k+1} = exp(A h) (I + h C^T Gamma C)^{-1}
    e_k``: a contraction for every ``h > 0`` and ``gamma > 0`` (the discrete
    twin of Theorem 1), first-order consistent with ``observer``; on
    noise-free data ``|e|^2`` falls to round-off.  Cost O(r N) per step: the
    ``r x r`` solve is precomputed.
``zoh``
    The continuous observer integrated exactly with ``y`` and ``u`` held
    over the step (matrix exponential of the Van Loan block
    ``[[A - F C, B, F], [0, 0, 0]]``).  This is what ``observer`` becomes
    when ``y`` is known only at samples; it has an error floor of order
    ``h``.  Cost O(N^2) per step.


Both share the interface and its implementation with the Kalman filter
(`beam_observer.core.observer_base.ModalObserver`); the factory with the
method registry is `beam_observer.core.observers.build_observer`.
"""

from beam_observer.core.errors import ParameterError
from beam_observer.core.modal import validate_gains
from beam_observer.core.observer_base import ModalObserver
from beam_observer.core.zoh import ZohFlow
import numpy as np

METHODS = ('sampled', 'zoh')
# An injection step whose r x r system is worse conditioned than this is refused.
MAX_INJECTION_CONDITION = 1e12


def injection_matrix(c1, gamma, weight):
    """
    ``K = h C1^T (I + h Gamma C1 C1^T)^{-1} Gamma``, shape (N, r).

    The implicit (backward-Euler) step of ``xi' = -C1^T Gamma C1 xi`` written
    with the Woodbury identity: ``(I + h C1^T Gamma C1)^{-1} = I - K C1``.
    """
    r = c1.shape[0]
    m = np.eye(r) + weight * gamma[:, None] * (c1 @ c1.T)
    return weight * c1.T @ np.linalg.solve(m, np.diag(gamma))


def check_injection(c1, gamma, weight):
    """
    Return `injection_matrix` after checking what the gains do, else raise `ParameterError`.

    Refused: gains whose ``r x r`` system ``I + h Gamma C1 C1^T`` is not finite
    or has a condition number above `MAX_INJECTION_CONDITION` (its solve
    would lose every digit), and an injection matrix that is not finite.
    """
    with np.errstate(over='ignore', invalid='ignore'):
        m = np.eye(c1.shape[0]) + weight * gamma[:, None] * (c1 @ c1.T)
        cond = np.linalg.cond(m) if np.all(np.isfinite(m)) else np.inf
        if not cond <= MAX_INJECTION_CONDITION:
            raise ParameterError(
                'gains', gamma.tolist(),
                f'gains whose injection step is well conditioned: cond(I + h Gamma C1 C1^T) '
                f'= {cond:.3g} > {MAX_INJECTION_CONDITION:g} at h = {weight:g} s')
        k = injection_matrix(c1, gamma, weight)
    if not np.all(np.isfinite(k)):
        raise ParameterError('gains', gamma.tolist(),
                             'gains whose injection matrix h C1^T (I + h Gamma C1 C1^T)^-1 '
                             'Gamma is finite')
    return k


class Observer(ModalObserver):
    """
    Sampled-data Luenberger observer for a `ModalSystem`.

    Parameters
    ----------
    system : ModalSystem
    gains : sequence of float
        ``gamma_s > 0``, one per output.
    dt : float
        Nominal step ``h`` (s): the sample period.
    method : {'sampled', 'zoh'}
    initial_state : ndarray, shape (2N,), optional
        ``zbar(0) = (xibar, etabar)``; zero by default.
    damping_ratio : float
        ``zeta`` of the model (``beam.damping_ratio``): see `ModalObserver`;
        ``zoh`` integrates the continuous observer with the damped ``A``.

    Notes
    -----
    ``step(y, u)`` consumes the sample ``y`` taken at the current estimate
    time and the input ``u`` held from then on, and advances the estimate by
    ``dt``.  For irregular sample times use ``propagate(tau, u)`` to move the
    estimate to the next sample time and ``correct(y)`` to fold it in
    (``sampled``), or ``step(y, u, tau)``.

    The estimator's interface (see the module docstring) is ``fold_in(y)``
    then ``propagate(tau, u)`` for every method: ``zoh`` holds the sample
    folded in and injects it over at most one nominal period ``dt`` of the
    propagation that follows; past that it propagates open loop (an output
    gap is not covered by a stale sample).

    """

    dwell = 0       # sampled and zoh maps are non-expansive: a switch away is always safe

    def __init__(self, system, gains, dt, method='sampled', initial_state=None,
                 damping_ratio=0.0):
        if method not in METHODS:
            raise ParameterError('method', method, ' or '.join(METHODS))
        super().__init__(system, dt, initial_state, damping_ratio)
        self.method = method
        self._fusable = method == 'sampled'
        self._y_held = None       # zoh: the sample folded in last
        self._hold_left = 0.0     # zoh: seconds the held sample still covers
        self.set_gains(gains)
        self.reset()

    # -- configuration --------------------------------------------------
    def prepare_gains(self, gains):
        """
        Validate gains ``gamma_s`` and build their matrices; return the call that installs them.

        Raises
        ------
        ParameterError
            If `gains` is not ``r`` finite positive numbers, or what they do is
            not usable: an ill-conditioned or non-finite injection step
            (`check_injection`) or non-finite ``zoh`` or fused step matrices;
            the old gains stay.

        """
        gamma = validate_gains(gains, self.system.n_outputs)
        k = check_injection(self.system.c1, gamma, self.dt)
        with np.errstate(over='ignore', invalid='ignore'):
            flow = ZohFlow(self.system, gamma, self.damping_ratio) if self.method == 'zoh' \
                else None
            zoh = flow.matrices(self.dt) if flow is not None else None
            fused = self.flow.step_matrix(k)
        if not np.all(np.isfinite(fused)) or (
                zoh is not None and not all(np.all(np.isfinite(x)) for x in zoh)):
            raise ParameterError('gains', gamma.tolist(),
                                 f'gains whose {self.method} step matrices are finite')

        def install():
            self.gamma, self._zoh, self._zoh_flow = gamma, zoh, flow
            self._set_nominal(k, fused)
        return install

    def _design_gain(self, weight):
        return injection_matrix(self.system.c1, self.gamma, weight)

    def _inject(self, k, d, xi, eta):
        xi += np.dot(k, d)

    def reset(self, initial_state=None):
        """Return the estimate to `initial_state` (default: the one given at construction)."""
        super().reset(initial_state)
        self._y_held, self._hold_left = None, 0.0

    # -- updates ----------------------------------------------------------
    def fold_in(self, y):
        """
        Use the sample `y` taken now: ``sampled`` corrects, ``zoh`` holds it.

        ``zoh`` injects the held sample continuously over the next nominal
        period of `propagate` (and no longer: see the class notes).
        """
        if self.method == 'zoh':
            self._y_held = self._valid_y(y).copy()
            self._hold_left = self.dt
            return self.innovation(self._y_held)
        return super().fold_in(y)

    def propagate(self, tau, u=None):
        """
        Advance by `tau` with `u` held: the exact flow of ``A`` (open loop).

        ``zoh`` with a sample held by `fold_in`: the continuous observer with
        that sample injected, over the part of `tau` the hold still covers
        (one nominal period from the sample), then open loop.
        """
        if self._y_held is None:
            super().propagate(tau, u)
            return
        if tau == 0:
            return
        self._check_tau(tau)
        u = self._valid_u(u)
        if self._y_held is not None:
            held = min(tau, self._hold_left)
            self._zoh_step(self._y_held, u, held)
            self._hold_left -= held
            if self._hold_left < 0.5e-9:        # stamps are whole nanoseconds
                self._y_held = None
            tau -= held
            if tau <= 0.0:
                return
        self._flow(tau, u)

    def step(self, y, u=None, tau=None):
        """Fold in `y` (taken now) and advance by `tau` (default ``dt``) with `u` held."""
        if self.method == 'sampled':
            if tau is None or tau == self.dt:
                self._step_nominal(y, u)       # the hot path: no further call level
            else:
                super().step(y, u, tau)
            return
        y = self._valid_y(y)
        u = self._valid_u(u)
        self._zoh_step(y, u, self.dt if tau is None else float(tau))
        self._y_held, self._hold_left = None, 0.0      # y is used up: no earlier hold survives

    def _zoh_step(self, y, u, tau):
        """Integrate the continuous observer over `tau`, `y` and `u` held (the one zoh path)."""
        if tau == self.dt:
            phi, gam_u, gam_y = self._zoh
            z = np.dot(phi, self.state)
            z += np.dot(gam_y, y)
            if u is not None:
                z += np.dot(gam_u, u)
        else:
            # Any other step length (jittered stamps): O(N^2) from the
            # eigendecomposition of A - F C, no matrix exponential (core/zoh.py).
            if not (np.isfinite(tau) and tau > 0):
                raise ValueError(f'tau must be finite and > 0, got {tau!r}')
            z = self._zoh_flow.advance(self.state, y, u, tau)
        n = self.system.n_modes
        self._xi[:] = z[:n]
        self._eta[:] = z[n:]
