"""
Exact error dynamics, decay rates and the paper's experiments.

The error ``e = z - zbar`` of the continuous observer obeys ``error``, ``e' =
(A - F C) e``.  At high mode counts this system is extremely stiff
(eigenvalues of ``A - F C`` reach about -1e9 at N = 40 for the default beam),
so it is never integrated with an ODE solver here.  `exact_error` evaluates
the solution in closed form, ``e(t) = V exp(Lambda t) V^-1 e(0)``, from the
eigendecomposition of `error_modes`: eigenvalues polished by Newton's method
on the ``r x r`` secular determinant (`beam_observer.core.secular`), so that
the small damping of the slow modes keeps its relative accuracy,
eigenvectors from the null vectors of that determinant, and ``V^-1`` from the
left eigenvectors ``J v`` (``J = diag(I, -I)``, since ``J (A - F C) J = (A - F
C)^T``).  Where that decomposition is not trustworthy (an ill-conditioned
eigenvector matrix, say near a double eigenvalue), it falls back on
``expm((A - F C) dt)^k e(0)``, which is exact up to rounding but carries a
relative error of order ``eps ||(A - F C) dt||`` into each step (about 3e-6
after 60 000 steps at N = 40).

Decay rates (polished on the secular determinant) are in
`beam_observer.studies.atlas` (`~beam_observer.studies.atlas.slowest_eigenvalue`),
the one-step error map of ``sampled`` is
`beam_observer.studies.atlas.sampled_error_map`, and the paper's constants
(initial error, gains) are in `beam_observer.core.paper`.
"""

from beam_observer.core.errors import ParameterError
from beam_observer.core.observer import Observer
from beam_observer.core.paper import paper_initial_error
from beam_observer.core.plant import input_vector, ModalPlant
from beam_observer.core.secular import (  # noqa: F401 (re-exported)
    error_modes, ErrorModes, MODAL_CONDITION_LIMIT, MODAL_DISTINCT, MODAL_RECONSTRUCTION_LIMIT,
    MODAL_RESIDUAL_LIMIT)
import numpy as np
from scipy.linalg import expm

EXACT_METHODS = ('auto', 'modal', 'expm')
# Output times per block of the vectorised evaluation (small enough for the
# block and its products to stay in cache: 256 is the fastest at N = 40).
MODAL_BLOCK = 256


def _ticker(progress, n_steps):
    """
    Call ``progress(fraction)`` about 20 times over a run; no-op when None.

    ``tick(k)`` reports when ``k`` has passed another twentieth of
    `n_steps` since the last report (callers may advance ``k`` by more than
    one), and at ``k = n_steps``.
    """
    if progress is None or n_steps <= 0:
        return lambda k: None
    every = max(1, n_steps // 20)
    last = [0]

    def tick(k):
        if k // every > last[0] or k == n_steps:
            last[0] = k // every
            progress(k / n_steps)

    return tick


def _expm_error(system, gains, e0, dt, n_steps, tick):
    phi = expm(system.error_generator(gains) * dt)
    out = np.empty((n_steps + 1, e0.size))
    out[0] = e0
    for k in range(n_steps):
        out[k + 1] = phi @ out[k]
        tick(k + 1)
    return out


def exact_error(system, gains, e0, dt, n_steps, progress=None, method='auto', info=None):
    """
    Exact solution of ``error`` on the grid ``t_k = k dt``, ``k = 0..n_steps``.

    Parameters
    ----------
    system : ModalSystem
        The model.
    gains : sequence of float
        ``gamma_s > 0``.
    e0 : ndarray, shape (2N,)
        ``e(0)``.
    dt : float
        Grid step (s).
    n_steps : int
        Number of steps.
    progress : callable, optional
        Called with the fraction done now and then.
    method : {'auto', 'modal', 'expm'}
        ``modal``: ``e(t_k) = V exp(Lambda t_k) V^-1 e0`` from `error_modes`,
        evaluated directly at every ``t_k`` (no accumulation over steps;
        relative error about 1e-13 of ``||e||^2`` over 60 s at N = 40);
        raises `ParameterError` if the decomposition is not usable.
        ``expm``: ``e(t_k) = expm((A - F C) dt)^k e0`` by repeated products
        (error growing with ``k``, see the module docstring).  ``auto``
        (default): ``modal`` where usable, else ``expm``.
    info : dict, optional
        If given, receives ``method`` (the one used), ``reason`` (why not
        ``modal``, or empty) and ``condition`` (`ErrorModes.condition`).

    Returns
    -------
    ndarray, shape (n_steps + 1, 2N)
        ``e(t_k)``.

    """
    if method not in EXACT_METHODS:
        raise ParameterError('method', method, ' or '.join(EXACT_METHODS))
    e0 = np.asarray(e0, dtype=float)
    tick = _ticker(progress, n_steps)
    modes = None
    reason = 'expm requested'
    if method != 'expm':
        modes = error_modes(system, gains)
        reason = modes.reason
        if not reason:
            coef = modes.coefficients(e0)
            back = modes.evaluate(np.zeros(1), coef)[0]
            miss = np.linalg.norm(back - e0) / max(np.linalg.norm(e0), 1e-300)
            if not miss <= MODAL_RECONSTRUCTION_LIMIT:
                reason = f'the modes reproduce e(0) to {miss:.1e} only'
        if reason and method == 'modal':
            raise ParameterError('method', method, f'usable modes ({reason}); use expm')
    if info is not None:
        info.update(method='expm' if reason else 'modal', reason=reason,
                    condition=modes.condition if modes is not None else float('nan'))
    if reason:
        return _expm_error(system, gains, e0, dt, n_steps, tick)
    return _modal_error(modes, coef, e0, dt, n_steps, tick)


def _modal_error(modes, coef, e0, dt, n_steps, tick):
    """
    `ErrorModes.evaluate` on the grid, in blocks of ``MODAL_BLOCK`` steps.

    ``exp(lambda t_k)`` is ``exp(lambda k0 dt) exp(lambda i dt)`` with both
    factors evaluated directly (``k = k0 + i``): two roundings per entry,
    whatever ``k``, and one table of ``exp`` for all blocks.
    """
    lam = modes.eigenvalues
    size = min(MODAL_BLOCK, n_steps + 1)
    table = np.exp(np.outer(np.arange(size) * dt, lam)) * (modes.weights * coef)
    tr, ti = table.real.copy(), table.imag.copy()
    vr, vi = modes.vectors.real.copy(), modes.vectors.imag.copy()
    out = np.empty((n_steps + 1, e0.size))
    for k0 in range(0, n_steps + 1, size):
        k1 = min(k0 + size, n_steps + 1)
        base = np.exp(lam * (k0 * dt))
        br, bi = base.real, base.imag
        m = k1 - k0
        pr = tr[:m] * br - ti[:m] * bi
        pi = tr[:m] * bi + ti[:m] * br
        block = out[k0:k1]
        np.matmul(pr, vr, out=block)
        block -= pi @ vi
        tick(k1 - 1)
    out[0] = e0
    return out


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


def paper_experiment(system, gamma, method, dt, n_steps, signal=None, progress=None):
    """
    Run the paper's experiment: ``||e_N(t)||^2`` from ``e(0) = 1/(j omega_j)`` at one gain.

    Parameters
    ----------
    system : ModalSystem
        The model.
    gamma : float
        The gain, on every output.
    method : str
        ``exact`` (`exact_error`), ``sampled`` (`sampled_error`) or ``zoh``
        (plant at ``e(0)`` and observer at 0 side by side, `simulate_observer`).
    dt : float
        The grid step (s).
    n_steps : int
        Steps of the run.
    signal : InputSignal, optional
        What drives the plant with ``zoh`` (``plant.input.*``).
    progress : callable, optional
        ``progress(fraction)``.

    Returns
    -------
    norm : ndarray, shape (n_steps + 1,)
        ``||e_N(t_k)||^2``.
    e : ndarray or None
        The error itself (None with ``zoh``).

    """
    e0 = paper_initial_error(system)
    gains = [gamma] * system.n_outputs
    if method == 'exact':
        e = exact_error(system, gains, e0, dt, n_steps, progress)
    elif method == 'sampled':
        e = sampled_error(system, gains, dt, e0, n_steps, progress)
    else:
        # zoh's error depends on the plant's motion: plant at e0, observer at 0,
        # driven by plant.input.* from the configuration.
        _, norm = simulate_observer(system, gains, dt, n_steps, 'zoh', plant_state=e0,
                                    signals=[signal] if signal is not None else (),
                                    progress=progress)
        return norm, None
    return np.sum(e ** 2, axis=1), e
