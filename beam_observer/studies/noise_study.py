"""
Estimation under noise: Luenberger (``sampled``) against the steady-state Kalman filter.

Every observer here updates ``zbar <- Phi (zbar + L (y_k - C zbar)) + G u``
(``L`` = the ``sampled`` injection ``h C1^T (I + h Gamma C1 C1^T)^{-1}
Gamma`` on ``xi``, or the Kalman gain ``K``), so its error after a step obeys::

    e_{k+1} = M e_k - Phi L v_k + g w_k,    M = Phi (I - L C),

with measurement noise ``v_k`` (covariance ``R``) and the random body force
``w_k`` (variance ``sigma_w^2``) that the plant feels and the observer does
not know.  Theory: the steady-state covariance solves the discrete Lyapunov
equation ``P = M P M^T + Phi L R L^T Phi^T + sigma_w^2 g g^T``; for the
Kalman gain it equals the Riccati solution (`beam_observer.core.kalman`),
and it is the smallest over all ``L``.  The Monte Carlo runs the real plant
(`ModalPlant`) and the real observers side by side on one noise sequence.

The time average of ``||e_k||^2`` over ``n`` stationary steps has variance
``(2 / n) (2 tr X - ||P||_F^2)`` to leading order in ``1 / n``, where ``X =
M X M^T + P P^T`` (sum of ``2 ||M^m P||_F^2`` over the lags ``m``: the
covariance of ``||e||^2`` of a Gaussian vector at two times).  That is the
tolerance a comparison of two RMS figures over a finite run can claim.
"""

from dataclasses import dataclass

from beam_observer.core.kalman import discrete_model
from beam_observer.core.modal import validate_gains
from beam_observer.core.observer import injection_matrix, Observer
from beam_observer.core.plant import ModalPlant
from beam_observer.studies.atlas import sampled_error_map, slowest_eigenvalue
import numpy as np
from scipy.linalg import solve_discrete_lyapunov


def error_map(observer):
    """
    ``M``, the noise gain ``Phi L`` and ``g`` of an observer (see the module docstring).

    Parameters
    ----------
    observer : Observer or KalmanObserver
        ``method`` ``sampled`` or ``kalman``.

    Returns
    -------
    m : ndarray, shape (2N, 2N)
        One-step error map.
    phi_l : ndarray, shape (2N, r)
        How measurement noise enters the error.
    g : ndarray, shape (2N,)
        How the body-force noise enters (column 0 of the ZOH input matrix).

    """
    system = observer.system
    n = system.n_modes
    if observer.method == 'kalman':
        phi, g, l_gain = observer.phi, observer.g, observer.gain
        return phi @ (np.eye(2 * n) - l_gain @ system.c_matrix()), phi @ l_gain, g
    if observer.method != 'sampled':
        raise ValueError(f'no one-step error map for method {observer.method!r}')
    phi, g = discrete_model(system, observer.dt)
    l_gain = np.vstack([injection_matrix(system.c1, observer.gamma, observer.dt),
                        np.zeros((n, system.n_outputs))])
    return sampled_error_map(system, observer.gamma, observer.dt), phi @ l_gain, g


def decay_rate(observer):
    """
    ``-ln rho(M) / h`` (1/s) of the one-step error map of `observer`.

    ``sampled``: the polished rate of `beam_observer.studies.atlas.slowest_eigenvalue`
    (the one the ``decay`` and ``tune`` commands print); ``kalman``: from the
    dense eigenvalues of its map (its gain has no secular structure).
    """
    if observer.method == 'sampled':
        return slowest_eigenvalue(observer.system, observer.gamma, 'sampled', observer.dt).rate
    m, _, _ = error_map(observer)
    return float(-np.log(np.abs(np.linalg.eigvals(m)).max()) / observer.dt)


def steady_covariance(observer, measurement_sigma, process_sigma):
    """
    Steady-state error covariance ``P`` of `observer` under the given noise (Lyapunov).

    Parameters
    ----------
    observer : Observer or KalmanObserver
        ``sampled`` or ``kalman``.
    measurement_sigma : ndarray, shape (r,)
        True measurement noise per output.
    process_sigma : float
        True body-force noise (N), ``>= 0``.

    Returns
    -------
    ndarray, shape (2N, 2N)
        ``P = M P M^T + Phi L R L^T Phi^T + sigma_w^2 g g^T``.

    """
    m, phi_l, g = error_map(observer)
    sv = np.asarray(measurement_sigma, float)
    q = (phi_l * sv ** 2) @ phi_l.T + process_sigma ** 2 * np.outer(g, g)
    p = solve_discrete_lyapunov(m, q)
    return 0.5 * (p + p.T)


def mean_square_std(m, p, n_samples):
    """
    Return the standard deviation of the time average of ``||e_k||^2`` over `n_samples` steps.

    Parameters
    ----------
    m : ndarray, shape (2N, 2N)
        One-step error map.
    p : ndarray, shape (2N, 2N)
        Stationary covariance.
    n_samples : int
        Length of the average.

    Returns
    -------
    float
        ``sqrt((2 / n) (2 tr X - ||P||_F^2))``, ``X = M X M^T + P P^T``.

    """
    x = solve_discrete_lyapunov(m, p @ p.T)
    return float(np.sqrt(max(2.0 * (2.0 * np.trace(x) - np.sum(p * p)), 0.0) / n_samples))


def settling_time(m, e0, floor, dt, max_steps):
    """
    First time the noise-free transient ``||M^k e0||^2`` falls to `floor`, or ``inf``.

    Parameters
    ----------
    m : ndarray, shape (2N, 2N)
        One-step error map.
    e0 : ndarray, shape (2N,)
        Initial error.
    floor : float
        Level to reach (the steady-state mean square ``tr P``).
    dt : float
        Step (s).
    max_steps : int
        Horizon.

    Returns
    -------
    float
        Seconds (``inf`` if not reached within the horizon).

    """
    e = np.array(e0, dtype=float)
    mt = m.T.copy()
    for k in range(max_steps + 1):
        if e @ e <= floor:
            return k * dt
        e = e @ mt
    return float('inf')


@dataclass(frozen=True)
class NoiseResult:
    """
    One observer's figures in a noise comparison.

    Attributes
    ----------
    name : str
        Label, e.g. ``luenberger gamma=6``.
    theory_ms : float
        ``tr P``: predicted steady-state mean of ``||e||^2``.
    theory_std : float
        Predicted standard deviation of `measured_ms` (finite run length).
    measured_ms : float
        Time average of ``||e_k||^2`` after the burn-in (Monte Carlo).
    settling : float
        `settling_time` to ``tr P`` from the initial error (s).
    rate : float
        ``-ln rho(M) / h`` (1/s), the transient's decay rate (`decay_rate`).
    trace : tuple of float
        ``||e_k||^2`` every ``record_every`` steps (empty unless asked for).

    """

    name: str
    theory_ms: float
    theory_std: float
    measured_ms: float
    settling: float
    rate: float
    trace: tuple = ()

    @property
    def theory_rms(self):
        """``sqrt(tr P)``."""
        return float(np.sqrt(self.theory_ms))

    @property
    def measured_rms(self):
        """``sqrt`` of the measured mean square."""
        return float(np.sqrt(self.measured_ms))


def compare(system, dt, observers, measurement_sigma, process_sigma, n_steps, burn_in,
            initial_error=None, seed=0, horizon=None, record_every=0, progress=None):
    """
    Run the plant with noise and several observers on one noise sequence; return figures.

    Parameters
    ----------
    system : ModalSystem
        The model (plant and observers).
    dt : float
        Sample step (s).
    observers : dict
        ``name -> Observer | KalmanObserver`` (``sampled`` or ``kalman``),
        all at step `dt`, started at zero.
    measurement_sigma : float or sequence of float
        True measurement noise (output units).
    process_sigma : float
        True body-force noise (N), ``>= 0``.
    n_steps : int
        Total steps.
    burn_in : int
        Steps discarded before averaging.
    initial_error : ndarray, shape (2N,), optional
        Plant initial state (observers start at 0); zero by default.
    seed : int
        Noise seed.
    horizon : int, optional
        Steps searched by `settling_time` (default `n_steps`).
    record_every : int
        Keep ``||e_k||^2`` every this many steps (0: none).
    progress : callable, optional
        Called with the fraction done now and then.

    Returns
    -------
    list of NoiseResult
        In the order of `observers`.

    """
    if not 0 <= burn_in < n_steps:
        raise ValueError('need 0 <= burn_in < n_steps')
    sv = np.broadcast_to(np.asarray(measurement_sigma, float), (system.n_outputs,))
    sw = float(process_sigma)
    if not (np.all(np.isfinite(sv)) and np.all(sv >= 0) and np.isfinite(sw) and sw >= 0):
        raise ValueError('noise levels must be finite and >= 0')
    e0 = np.zeros(2 * system.n_modes) if initial_error is None else np.asarray(initial_error)
    plant = ModalPlant(system, dt, e0)
    rng = np.random.default_rng(seed)
    names = list(observers)
    obs = [observers[k] for k in names]
    acc = np.zeros(len(obs))
    traces = [[] for _ in obs]
    u = np.zeros(system.n_inputs)
    every = max(1, n_steps // 20)
    for k in range(n_steps):
        y = plant.output() + sv * rng.standard_normal(system.n_outputs)
        for o in obs:
            o.step(y)
        u[0] = sw * rng.standard_normal()
        plant.step(u)
        record = record_every and (k + 1) % record_every == 0
        if k + 1 > burn_in or record:
            for i, o in enumerate(obs):
                e2 = np.sum((plant.xi - o.xi) ** 2) + np.sum((plant.eta - o.eta) ** 2)
                if k + 1 > burn_in:
                    acc[i] += e2
                if record:
                    traces[i].append(e2)
        if progress is not None and (k + 1) % every == 0:
            progress((k + 1) / n_steps)
    n_avg = n_steps - burn_in
    out = []
    for name, o, a, tr_k in zip(names, obs, acc, traces):
        p = steady_covariance(o, sv, sw)
        m, _, _ = error_map(o)
        tr = float(np.trace(p))
        out.append(NoiseResult(name, tr, mean_square_std(m, p, n_avg), float(a / n_avg),
                               settling_time(m, e0, tr, dt, horizon or n_steps),
                               decay_rate(o), tuple(tr_k)))
    return out


def luenberger(system, gains, dt):
    """Return the ``sampled`` Luenberger observer with `gains` (validated), started at zero."""
    return Observer(system, validate_gains(gains, system.n_outputs), dt, 'sampled')
