"""
A steady-state discrete Kalman filter for the sampled modal model (``observer.method: kalman``).

The alternative to the Luenberger observer ``observer`` when the sensors are
noisy.  The plant of ``linsys``-``output`` sampled with step ``h`` and the
input held is exact::

    z_{k+1} = Phi z_k + G (u_k + w_k e_0),    y_k = C z_k + v_k,

with ``Phi = exp(A h)`` (one rotation by ``omega_j h`` per mode), ``G`` the
zero-order-hold input matrix (`beam_observer.core.flow.ModalFlow`), ``w_k``
a random body force held over the step (standard deviation
``process_sigma``, N: it enters through column 0 of ``G``, ``b_j0 = W_j(l0)``)
and ``v_k`` white measurement noise (``measurement_sigma`` per output).  With
``Q = sigma_w^2 g g^T`` (``g`` = column 0 of ``G``) and ``R =
diag(sigma_v^2)`` the predicted error covariance ``P`` solves the discrete
algebraic Riccati equation::

    P = Phi P Phi^T - Phi P C^T (C P C^T + R)^{-1} C P Phi^T + Q,

and the filter gain is ``K = P C^T (C P C^T + R)^{-1}``.  Each step folds in
the sample (``zbar <- zbar + K (y - C zbar)``) and then applies the exact flow
over ``h``, like ``method: sampled``, whose injection
``h C1^T (I + h Gamma C1 C1^T)^{-1} Gamma`` it replaces by ``K``.  Unlike
that injection, ``K`` also corrects ``eta``.  Among all observers of this
form (any constant gain) it has the smallest steady-state mean-square error
when the noise model is right.
"""

from beam_observer.core.errors import ParameterError
from beam_observer.core.flow import flow_for
from beam_observer.core.modal import validate_gains
from beam_observer.core.observer_base import ModalObserver
import numpy as np
from scipy.linalg import solve_discrete_are


def noise_parameters(measurement_sigma, process_sigma, n_outputs):
    """
    Validate the noise levels; return ``(sigma_v per output, sigma_w)``.

    Parameters
    ----------
    measurement_sigma : float or sequence of float
        One value for every output, or one per output; finite and ``> 0``.
    process_sigma : float
        Standard deviation of the body force (N) held over each step; finite
        and ``> 0`` (with none, the conservative model would never forget its
        initial estimate: the steady-state gain would be zero).
    n_outputs : int
        ``r``.

    Returns
    -------
    sigma_v : ndarray, shape (r,)
        Measurement noise per output.
    sigma_w : float
        Body-force noise (N).

    """
    name = 'measurement_sigma'
    try:
        sv = np.array(measurement_sigma, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise ParameterError(name, measurement_sigma, 'numbers > 0') from None
    if sv.size not in (1, n_outputs):
        raise ParameterError(name, sv.tolist(), f'1 or {n_outputs} values (got {sv.size})')
    if not np.all(np.isfinite(sv)) or np.any(sv <= 0):
        raise ParameterError(name, sv.tolist(), 'every value finite and > 0')
    try:
        sw = float(process_sigma)
    except (TypeError, ValueError):
        raise ParameterError('process_sigma', process_sigma, 'a number > 0 (N)') from None
    if not (np.isfinite(sw) and sw > 0):
        raise ParameterError('process_sigma', process_sigma,
                             'a finite number > 0 (N); with no process noise the steady-state '
                             'gain is zero')
    return np.broadcast_to(sv, (n_outputs,)).copy(), sw


def discrete_model(system, tau, damping_ratio=0.0):
    """
    Return ``Phi = exp(A tau)`` and ``g``, the body-force column of the ZOH input matrix.

    Parameters
    ----------
    system : ModalSystem
        The truncated model (``linsys``).
    tau : float
        Step (s).
    damping_ratio : float
        ``zeta`` of the model (``beam.damping_ratio``): ``A`` with modal
        damping ``2 zeta omega_j`` (`beam_observer.core.flow.DampedFlow`).

    Returns
    -------
    phi : ndarray, shape (2N, 2N)
        One rotation by ``omega_j tau`` per mode (damped: one 2 x 2 map),
        ordered ``(xi, eta)``.
    g : ndarray, shape (2N,)
        Response of ``(xi, eta)`` to a unit body force held over `tau`.

    """
    phi, g = flow_for(system.omega, system.b1, tau, damping_ratio).matrix()
    return phi, g[:, 0].copy()


def kalman_design(system, tau, sigma_v, sigma_w, damping_ratio=0.0):
    """
    Steady-state filter for step `tau`: ``Phi``, ``g``, ``P`` and ``K`` (see module docstring).

    Parameters
    ----------
    system : ModalSystem
        The truncated model.
    tau : float
        Sample step ``h`` (s).
    sigma_v : ndarray, shape (r,)
        Measurement noise per output.
    sigma_w : float
        Body-force noise (N).
    damping_ratio : float
        ``zeta`` of the model (`discrete_model`).

    Returns
    -------
    phi : ndarray, shape (2N, 2N)
        ``exp(A h)``.
    g : ndarray, shape (2N,)
        Body-force column of the zero-order-hold input matrix.
    p : ndarray, shape (2N, 2N)
        Predicted steady-state error covariance (DARE solution).
    k : ndarray, shape (2N, r)
        Filter gain ``P C^T (C P C^T + R)^{-1}``.

    Raises
    ------
    ParameterError
        If the Riccati equation has no stabilising solution (a mode that
        neither the body force excites nor a sensor sees).

    """
    phi, g = discrete_model(system, tau, damping_ratio)
    c = system.c_matrix()
    q = sigma_w ** 2 * np.outer(g, g)
    r = np.diag(sigma_v ** 2)
    try:
        p = solve_discrete_are(phi.T, c.T, q, r)
    except (np.linalg.LinAlgError, ValueError) as err:
        raise ParameterError('sigma_w', sigma_w,
                             f'a noise model with a stabilising Riccati solution ({err})'
                             ) from None
    if not np.all(np.isfinite(p)):
        raise ParameterError('sigma_w', sigma_w,
                             'a noise model with a finite Riccati solution')
    p = 0.5 * (p + p.T)
    s = c @ p @ c.T + r
    k = np.linalg.solve(s, c @ p).T
    return phi, g, p, k


def dwell_samples(error_map, limit=100_000):
    """
    Smallest ``n`` with ``||M^m||_2 <= 1/2`` for every ``m`` in ``[n, 2n)``, or `limit`.

    Then every run of ``m >= n`` steps contracts the error by at least half:
    ``m`` splits into pieces of lengths in ``[n, 2n)``, each of norm
    ``<= 1/2``.  A Kalman step alone is not a contraction in the Euclidean
    modal norm (``||Phi (I - K C)||_2`` is 19 at N = 16 with the default
    noise model, although its spectral radius is below 1): a method switch
    away from the filter before it has run ``n`` samples could expand the
    error, and a sequence of such switches diverge.  The Frobenius norm
    (an upper bound of the 2-norm) is used, one matrix product per power.

    Parameters
    ----------
    error_map : ndarray, shape (2N, 2N)
        ``M``, the error map of one sample step.
    limit : int
        Most powers tried; returned if the bound is not reached by then.

    Returns
    -------
    int

    """
    power = np.eye(error_map.shape[0])
    last_above = 0
    for m in range(1, 2 * limit):
        power = error_map @ power
        if np.sqrt(np.einsum('ij,ij->', power, power)) > 0.5:
            last_above = m
            if m >= limit:
                return limit
        elif m >= 2 * last_above + 1:
            return last_above + 1
    return limit


class KalmanObserver(ModalObserver):
    """
    Steady-state discrete Kalman filter with the interface of `Observer`.

    Parameters
    ----------
    system : ModalSystem
        The model (the same as the plant's).
    dt : float
        Nominal sample step ``h`` (s).
    measurement_sigma : float or sequence of float
        Measurement noise, one value or one per output (output units).
    process_sigma : float
        Body-force noise (N) held over each step.
    initial_state : ndarray, shape (2N,), optional
        ``zbar(0)``; zero by default.
    damping_ratio : float
        ``zeta`` of the model (``beam.damping_ratio``): ``Phi`` and the flow
        are damped (`beam_observer.core.observer_base.ModalObserver`).

    Notes
    -----
    ``step(y, u)`` folds in ``y`` (taken now) and advances by ``dt`` with
    ``u`` held, like `Observer`, through the same fused product
    (`ModalObserver._step_nominal`: here ``K`` corrects ``eta`` as well).
    ``correct(y, weight)`` with a ``weight`` other than ``dt`` uses the
    steady-state gain of a filter sampled every ``weight`` seconds (computed
    once and cached).

    The estimator's interface is that of `Observer` (the common base
    `ModalObserver`): ``fold_in`` is `correct`, ``propagate`` the exact flow,
    ``predict`` the open-loop prediction, ``set_gains`` validates the gains
    and keeps them out of the filter.  ``dwell`` (`dwell_samples` of the
    error map ``Phi (I - K C)``) is the number of samples the filter must
    fold in before a switch away from it cannot expand the error; it is
    computed once, on first use (`beam_observer.core.observer.build_observer`
    asks at construction, so that a refused switch answers at once).

    """

    method = 'kalman'

    def __init__(self, system, dt, measurement_sigma, process_sigma, initial_state=None,
                 damping_ratio=0.0):
        super().__init__(system, dt, initial_state, damping_ratio)
        self.set_noise(measurement_sigma, process_sigma)
        self.reset()

    # -- configuration --------------------------------------------------
    def set_noise(self, measurement_sigma, process_sigma):
        """
        Validate new noise levels and redesign the gain (all-or-nothing).

        Parameters
        ----------
        measurement_sigma : float or sequence of float
            One value or one per output, ``> 0``.
        process_sigma : float
            Body-force noise (N), ``> 0``.

        Raises
        ------
        ParameterError
            On invalid levels; the old filter stays.

        """
        sv, sw = noise_parameters(measurement_sigma, process_sigma, self.system.n_outputs)
        phi, g, p, k = kalman_design(self.system, self.dt, sv, sw, self.damping_ratio)
        n = self.system.n_modes
        fused = self.flow.step_matrix(k[:n] + 1j * k[n:])
        self.measurement_sigma, self.process_sigma = sv, sw
        self.phi, self.g, self.covariance, self.gain = phi, g, p, k
        self._set_nominal(k, fused)
        self._dwell = None

    def prepare_gains(self, gains):
        """
        Validate the Luenberger gains ``gamma_s``; the filter does not use them (nothing to apply).

        They matter only after a switch to ``sampled`` or ``zoh`` (which
        builds a new observer from the settings).

        Raises
        ------
        ParameterError
            If `gains` is not ``r`` finite positive numbers.

        """
        validate_gains(gains, self.system.n_outputs)
        return _unchanged

    def _design_gain(self, weight):
        return kalman_design(self.system, float(weight), self.measurement_sigma,
                             self.process_sigma, self.damping_ratio)[3]

    def _inject(self, k, d, xi, eta):
        dz = np.dot(k, d)
        n = self.system.n_modes
        xi += dz[:n]
        eta += dz[n:]

    @property
    def dwell(self):
        """`dwell_samples` of `error_map`, computed on first use (seconds at N = 40)."""
        if self._dwell is None:
            self._dwell = dwell_samples(self.error_map)
        return self._dwell

    @property
    def error_map(self):
        """``M = Phi (I - K C)``: ``e <- M e`` over one nominal sample step."""
        return self.phi @ (np.eye(self.phi.shape[0]) - self.gain @ self.system.c_matrix())

    @property
    def filtered_covariance(self):
        """``(I - K C) P``: the error covariance right after `correct`."""
        return self.covariance - self.gain @ self.system.c_matrix() @ self.covariance

    def correct(self, y, weight=None):
        """
        Fold in the sample `y` taken now: ``zbar <- zbar + K (y - C1 xibar)``.

        Parameters
        ----------
        y : ndarray, shape (r,)
            The sample.
        weight : float, optional
            Sample spacing (s) the steady-state gain is designed for; the
            nominal ``dt`` by default.

        """
        super().correct(y, weight)


def _unchanged():
    """Apply nothing (`KalmanObserver.prepare_gains`)."""
