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
"""

from beam_observer.model.errors import ParameterError
from beam_observer.model.flow import ModalFlow
from beam_observer.model.modal import validate_gains
import numpy as np
from scipy.linalg import expm

METHODS = ('sampled', 'zoh')


def injection_matrix(c1, gamma, weight):
    """
    ``K = h C1^T (I + h Gamma C1 C1^T)^{-1} Gamma``, shape (N, r).

    The implicit (backward-Euler) step of ``xi' = -C1^T Gamma C1 xi`` written
    with the Woodbury identity: ``(I + h C1^T Gamma C1)^{-1} = I - K C1``.
    """
    r = c1.shape[0]
    m = np.eye(r) + weight * gamma[:, None] * (c1 @ c1.T)
    return weight * c1.T @ np.linalg.solve(m, np.diag(gamma))


def zoh_matrices(system, gamma, tau):
    """
    Exact discretisation of ``observer`` with ``u`` and ``y`` held over `tau`.

    Returns
    -------
    phi : ndarray, shape (2N, 2N)
        ``exp((A - F C) tau)``.
    gam_u, gam_y : ndarray, shapes (2N, k + 1) and (2N, r)
        ``int_0^tau exp((A - F C) s) ds B`` and the same with ``F``.

    """
    n2, k1, r = 2 * system.n_modes, system.n_inputs, system.n_outputs
    f = np.vstack([system.c1.T * gamma[None, :], np.zeros((system.n_modes, r))])
    big = np.zeros((n2 + k1 + r, n2 + k1 + r))
    big[:n2, :n2] = system.a_matrix() - f @ system.c_matrix()
    big[:n2, n2:n2 + k1] = system.b_matrix()
    big[:n2, n2 + k1:] = f
    e = expm(big * tau)
    return e[:n2, :n2], e[:n2, n2:n2 + k1], e[:n2, n2 + k1:]


class Observer:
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

    Notes
    -----
    ``step(y, u)`` consumes the sample ``y`` taken at the current estimate
    time and the input ``u`` held from then on, and advances the estimate by
    ``dt``.  For irregular sample times use ``propagate(tau, u)`` to move the
    estimate to the next sample time and ``correct(y)`` to fold it in
    (``sampled``), or ``step(y, u, tau)``.

    """

    def __init__(self, system, gains, dt, method='sampled', initial_state=None):
        if method not in METHODS:
            raise ParameterError('observer.method', method, ' or '.join(METHODS))
        if not (np.isfinite(dt) and dt > 0):
            raise ParameterError('observer.rate', 1.0 / dt if dt else dt, 'a finite rate > 0 Hz')
        self.system = system
        self.method = method
        self.dt = float(dt)
        self._flows = {}
        self.flow = self._flow(self.dt)
        self._initial = np.zeros(2 * system.n_modes) if initial_state is None \
            else np.array(initial_state, dtype=float)
        if self._initial.shape != (2 * system.n_modes,) or not np.all(np.isfinite(self._initial)):
            raise ValueError(f'initial_state must be {2 * system.n_modes} finite values')
        self.xi = np.empty(system.n_modes)
        self.eta = np.empty(system.n_modes)
        self._zoh_cache = {}
        self.set_gains(gains)
        self.reset()

    # -- configuration --------------------------------------------------
    def set_gains(self, gains):
        """
        Validate and apply new gains ``gamma_s`` (all-or-nothing).

        Raises
        ------
        ParameterError
            If `gains` is not ``r`` finite positive numbers; the old gains stay.

        """
        gamma = validate_gains(gains, self.system.n_outputs)
        k = injection_matrix(self.system.c1, gamma, self.dt)
        zoh = zoh_matrices(self.system, gamma, self.dt) if self.method == 'zoh' else None
        self.gamma, self._k, self._zoh = gamma, k, zoh
        self._k_cache = {self.dt: k}
        self._zoh_cache = {self.dt: zoh} if zoh is not None else {}

    def reset(self, initial_state=None):
        """Return the estimate to `initial_state` (default: the one given at construction)."""
        z0 = self._initial if initial_state is None else np.asarray(initial_state, dtype=float)
        n = self.system.n_modes
        self.xi[:] = z0[:n]
        self.eta[:] = z0[n:]

    @property
    def state(self):
        """``zbar = (xibar, etabar)`` as a new array of length 2N."""
        return np.concatenate([self.xi, self.eta])

    # -- updates ----------------------------------------------------------
    def _flow(self, tau):
        flow = self._flows.get(tau)
        if flow is None:
            if len(self._flows) > 64:
                self._flows.clear()
            flow = self._flows[tau] = ModalFlow(self.system.omega, self.system.b1, tau)
        return flow

    def _check(self, y, u):
        y = np.asarray(y, dtype=float)
        if y.shape != (self.system.n_outputs,) or not np.all(np.isfinite(y)):
            raise ValueError(f'y must be {self.system.n_outputs} finite values, got {y!r}')
        if u is not None:
            u = np.asarray(u, dtype=float)
            if u.shape != (self.system.n_inputs,) or not np.all(np.isfinite(u)):
                raise ValueError(f'u must be {self.system.n_inputs} finite values, got {u!r}')
        return y, u

    def innovation(self, y):
        """``y - C1 xibar``, the output prediction error."""
        return np.asarray(y, dtype=float) - self.system.c1 @ self.xi

    def correct(self, y, weight=None):
        """
        Fold in the sample `y` taken now (``sampled``: the implicit injection step).

        Parameters
        ----------
        y : ndarray, shape (r,)
            The sample.
        weight : float, optional
            The ``h`` of the injection step; the nominal ``dt`` by default.

        """
        y, _ = self._check(y, None)
        if weight is None or weight == self.dt:
            k = self._k
        else:
            if not (np.isfinite(weight) and weight > 0):
                raise ValueError(f'weight must be finite and > 0, got {weight!r}')
            k = self._k_cache.get(weight)
            if k is None:
                if len(self._k_cache) > 64:
                    self._k_cache = {self.dt: self._k}
                k = self._k_cache[weight] = injection_matrix(self.system.c1, self.gamma, weight)
        self.xi += k @ (y - self.system.c1 @ self.xi)

    def propagate(self, tau, u=None):
        """Open-loop prediction: the exact flow of ``A`` over `tau` with `u` held."""
        if tau == 0:
            return
        if not (np.isfinite(tau) and tau > 0):
            raise ValueError(f'tau must be finite and >= 0, got {tau!r}')
        if u is not None:
            _, u = self._check(np.zeros(self.system.n_outputs), u)
        flow = self.flow if tau == self.dt else self._flow(tau)
        flow.apply(self.xi, self.eta, u)

    def step(self, y, u=None, tau=None):
        """Fold in `y` (taken now) and advance by `tau` (default ``dt``) with `u` held."""
        y, u = self._check(y, u)
        tau = self.dt if tau is None else float(tau)
        if self.method == 'sampled':
            self.correct(y)
            self.propagate(tau, u)
            return
        mats = self._zoh_cache.get(tau)
        if mats is None:
            if not (np.isfinite(tau) and tau > 0):
                raise ValueError(f'tau must be finite and > 0, got {tau!r}')
            if len(self._zoh_cache) > 64:
                self._zoh_cache = {self.dt: self._zoh}
            mats = self._zoh_cache[tau] = zoh_matrices(self.system, self.gamma, tau)
        phi, gam_u, gam_y = mats
        z = phi @ self.state + gam_y @ y
        if u is not None:
            z += gam_u @ u
        n = self.system.n_modes
        self.xi[:] = z[:n]
        self.eta[:] = z[n:]
