"""
Exact error dynamics, decay rates and the paper's experiments.

The error ``e = z - zbar`` of the continuous observer obeys ``error``, ``e' =
(A - F C) e``.  At high mode counts this system is extremely stiff
(eigenvalues of ``A - F C`` reach about -1e9 at N = 40 for the default beam),
so it is never integrated with an ODE solver here: ``e(t)`` on a uniform grid
is ``expm((A - F C) dt)^k e(0)``, exact up to rounding.

Decay rates are those of ``||e||`` (``||e||^2`` decays twice as fast):

- continuous: ``-max Re lambda(A - F C)`` (the spectral abscissa, negated);
- ``sampled`` at step ``h``: ``-ln rho(M) / h`` with ``M = exp(A h) (I + h
  C^T Gamma C)^{-1}`` the error map of one step.
"""

from dataclasses import dataclass

from beam_observer.model.modal import validate_gains
from beam_observer.model.observer import injection_matrix, Observer
from beam_observer.model.plant import input_vector, ModalPlant
import numpy as np
from scipy.linalg import expm


def paper_initial_error(system):
    """``Delta_j(0) = delta_j(0) = 1 / (j omega_j)`` (section ``sec_simulations``)."""
    d = 1.0 / (np.arange(1, system.n_modes + 1) * system.omega)
    return np.concatenate([d, d])


def _ticker(progress, n_steps):
    """Call ``progress(fraction)`` about 20 times over a run; no-op when None."""
    if progress is None:
        return lambda k: None
    every = max(1, n_steps // 20)
    return lambda k: progress(k / n_steps) if k % every == 0 or k == n_steps else None


def exact_error(system, gains, e0, dt, n_steps, progress=None):
    """
    Exact solution of ``error`` on the grid ``t_k = k dt``, ``k = 0..n_steps``.

    `progress`, if given, is called with the fraction done now and then.

    Returns
    -------
    ndarray, shape (n_steps + 1, 2N)
        ``e(t_k) = expm((A - F C) dt)^k e0``.

    """
    phi = expm(system.error_generator(gains) * dt)
    out = np.empty((n_steps + 1, e0.size))
    out[0] = e0
    tick = _ticker(progress, n_steps)
    for k in range(n_steps):
        out[k + 1] = phi @ out[k]
        tick(k + 1)
    return out


def sampled_error_map(system, gains, dt):
    """Dense one-step error map of ``method: sampled``, ``exp(A h) (I + h C^T Gamma C)^{-1}``."""
    gamma = validate_gains(gains, system.n_outputs)
    n = system.n_modes
    k = injection_matrix(system.c1, gamma, dt)
    correct = np.eye(2 * n)
    correct[:n, :n] -= k @ system.c1
    return expm(system.a_matrix() * dt) @ correct


def sampled_error(system, gains, dt, e0, n_steps, progress=None):
    """
    Error of the ``sampled`` observer, computed by running `Observer` itself.

    By linearity the error does not depend on the plant or its input: an
    observer started at ``-e0`` on the zero plant has ``zbar_k = -e_k``.

    Returns
    -------
    ndarray, shape (n_steps + 1, 2N)

    """
    obs = Observer(system, gains, dt, 'sampled', initial_state=-np.asarray(e0))
    y0 = np.zeros(system.n_outputs)
    out = np.empty((n_steps + 1, e0.size))
    out[0] = e0
    n = system.n_modes
    tick = _ticker(progress, n_steps)
    for k in range(n_steps):
        obs.step(y0)
        out[k + 1, :n] = -obs.xi
        out[k + 1, n:] = -obs.eta
        tick(k + 1)
    return out


@dataclass(frozen=True)
class DecayRate:
    """
    Asymptotic decay rate of ``||e||``.

    Attributes
    ----------
    rate : float
        ``sigma`` in 1/s: ``||e(t)|| ~ exp(-sigma t)``.
    eigenvalue : complex
        The slowest eigenvalue (continuous: of ``A - F C``; sampled: its
        continuous equivalent ``log(lambda) / h``).
    slowest_mode : int
        1-based index of the mode that dominates the slowest eigenvector.

    """

    rate: float
    eigenvalue: complex
    slowest_mode: int


def _slowest(values, vectors, n, to_rate):
    i = int(np.argmax([to_rate(v) * -1 for v in values]))
    v = vectors[:, i]
    weight = np.abs(v[:n]) ** 2 + np.abs(v[n:]) ** 2
    return i, int(np.argmax(weight)) + 1


def decay_rate_continuous(system, gains):
    """Decay rate of ``||e||`` for ``error``: ``-max Re lambda(A - F C)``."""
    values, vectors = np.linalg.eig(system.error_generator(gains))
    i, mode = _slowest(values, vectors, system.n_modes, lambda v: -v.real)
    return DecayRate(float(-values[i].real), complex(values[i]), mode)


def decay_rate_sampled(system, gains, dt):
    """Decay rate of ``||e||`` for ``method: sampled``: ``-ln rho(M) / h``."""
    values, vectors = np.linalg.eig(sampled_error_map(system, gains, dt))
    i, mode = _slowest(values, vectors, system.n_modes, lambda v: -np.log(abs(v)))
    lam = complex(values[i])
    return DecayRate(float(-np.log(abs(lam)) / dt), complex(np.log(lam) / dt), mode)


def simulate_observer(system, gains, dt, n_steps, method='sampled', plant_state=None,
                      signals=(), estimate_state=None, noise=None, progress=None):
    """
    Run the exact plant and an `Observer` side by side; return ``||z - zbar||^2``.

    Parameters
    ----------
    system : ModalSystem
        The beam (plant and observer use the same model).
    gains : sequence of float
        ``gamma_s``.
    dt : float
        Sample period = observer step (s).
    n_steps : int
        Number of steps.
    method : {'sampled', 'zoh'}
        Observer discretisation.
    plant_state, estimate_state : ndarray, shape (2N,), optional
        Initial ``z`` and ``zbar`` (zero by default).
    signals : sequence of InputSignal
        Plant input (also given to the observer, as in ``observer``).
    noise : MeasurementNoise, optional
        Measurement noise added to the plant output.
    progress : callable, optional
        Called with the fraction done now and then.

    Returns
    -------
    t : ndarray, shape (n_steps + 1,)
    e_norm_sq : ndarray, shape (n_steps + 1,)

    """
    plant = ModalPlant(system, dt, plant_state, noise)
    obs = Observer(system, gains, dt, method, estimate_state)
    e = np.empty(n_steps + 1)
    e[0] = np.sum((plant.state - obs.state) ** 2)
    tick = _ticker(progress, n_steps)
    for k in range(n_steps):
        u = input_vector(signals, system.n_inputs, plant.time)
        y = plant.output()
        obs.step(y, u)
        plant.step(u)
        e[k + 1] = np.sum((plant.xi - obs.xi) ** 2) + np.sum((plant.eta - obs.eta) ** 2)
        tick(k + 1)
    return np.arange(n_steps + 1) * dt, e
