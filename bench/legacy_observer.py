"""
The ``sampled`` update as first shipped (commit e7db186), kept for before/after timing.

`bench_observer_step` times this copy beside the current `Observer` in the
same run, so the effect of the optimisation is measured under the same
machine load.  The code below is that commit's ``Observer.step`` path
(``_check``, ``innovation``, ``correct``, ``propagate``) and
``ModalFlow.apply``, unchanged except that configuration other than the
nominal step is left out.
"""

from beam_observer.core.observer import injection_matrix
import numpy as np


class LegacyFlow:
    """
    ``ModalFlow`` of commit e7db186: exact flow of ``A`` over `tau`.

    Parameters
    ----------
    omega : ndarray, shape (N,)
        Modal frequencies (rad/s).
    b1 : ndarray, shape (N, k + 1)
        Input matrix ``B1``.
    tau : float
        Step length (s).

    """

    def __init__(self, omega, b1, tau):
        self.tau = float(tau)
        theta = np.asarray(omega) * self.tau
        self.cos = np.cos(theta)
        self.sin = np.sin(theta)
        one_minus_cos = 2.0 * np.sin(0.5 * theta) ** 2
        self.input_xi = (one_minus_cos / omega)[:, None] * b1
        self.input_eta = (self.sin / omega)[:, None] * b1
        self._tmp = np.empty_like(self.cos)

    def apply(self, xi, eta, u=None):
        """
        Advance ``(xi, eta)`` in place by ``tau`` with input `u` held.

        Parameters
        ----------
        xi, eta : ndarray, shape (N,)
            Modified in place.
        u : ndarray, shape (k + 1,), optional
            Input held over the step.

        """
        tmp = self._tmp
        np.multiply(self.sin, eta, out=tmp)
        eta *= self.cos
        eta -= self.sin * xi
        xi *= self.cos
        xi += tmp
        if u is not None:
            xi += self.input_xi @ u
            eta += self.input_eta @ u


class LegacyObserver:
    """
    ``Observer(method='sampled')`` of commit e7db186, nominal step only.

    Parameters
    ----------
    system : ModalSystem
        The modal model.
    gains : sequence of float
        ``gamma_s``.
    dt : float
        Step ``h`` (s).
    initial_state : ndarray, shape (2N,), optional
        ``zbar(0)``; zero by default.

    """

    def __init__(self, system, gains, dt, initial_state=None):
        self.system = system
        self.dt = float(dt)
        self.flow = LegacyFlow(system.omega, system.b1, self.dt)
        n = system.n_modes
        z0 = np.zeros(2 * n) if initial_state is None else np.asarray(initial_state, float)
        self.xi, self.eta = z0[:n].copy(), z0[n:].copy()
        self.gamma = np.asarray(gains, dtype=float)
        self._k = injection_matrix(system.c1, self.gamma, self.dt)

    @property
    def state(self):
        """``zbar = (xibar, etabar)`` as a new array."""
        return np.concatenate([self.xi, self.eta])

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
        Fold in the sample `y` (the implicit injection step).

        Parameters
        ----------
        y : ndarray, shape (r,)
            The sample.
        weight : None
            Only the nominal step is kept in this copy.

        """
        y, _ = self._check(y, None)
        k = self._k
        self.xi += k @ (y - self.system.c1 @ self.xi)

    def propagate(self, tau, u=None):
        """
        Advance by the exact flow of ``A`` over `tau` with `u` held.

        Parameters
        ----------
        tau : float
            Must be the nominal step in this copy.
        u : ndarray, shape (k + 1,), optional
            Input held over the step.

        """
        if tau == 0:
            return
        if not (np.isfinite(tau) and tau > 0):
            raise ValueError(f'tau must be finite and >= 0, got {tau!r}')
        if u is not None:
            _, u = self._check(np.zeros(self.system.n_outputs), u)
        self.flow.apply(self.xi, self.eta, u)

    def step(self, y, u=None, tau=None):
        """
        Fold in `y` and advance by one step with `u` held.

        Parameters
        ----------
        y : ndarray, shape (r,)
            The sample taken now.
        u : ndarray, shape (k + 1,), optional
            Input held over the step.
        tau : None
            Only the nominal step is kept in this copy.

        """
        y, u = self._check(y, u)
        tau = self.dt if tau is None else float(tau)
        self.correct(y)
        self.propagate(tau, u)
