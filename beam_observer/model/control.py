"""
Observer-based vibration control: a discrete LQR on the observer's model, the spillover check.

The controller is ``u = -K zbar``, with ``zbar = (xibar, etabar)`` the
observer's estimate in the order the observer node publishes it on
``estimate`` (``position`` = ``xibar``, ``velocity`` = ``etabar``, names
``mode_1 .. mode_N``).  In the paper's coordinates ``xi_j = omega_j q_j``,
``eta_j = q_j'`` (``q_j`` the modal displacement of mass-normalised modes),
so the energy of mode ``j`` is

    E_j = (xi_j^2 + eta_j^2) / 2

(kinetic ``eta_j^2 / 2`` plus strain ``omega_j^2 q_j^2 / 2``; ``|z|^2 = 2
sum E_j``, as `beam_observer.model.plant.ModalPlant.energy` says).

`design_lqr`
    The discrete LQR on the exact zero-order-hold discretisation of the
    ``N``-mode model ``linsys`` at the sample period ``dt`` (the flow of
    `beam_observer.model.flow.ModalFlow`: a rotation by ``omega_j dt`` per
    mode plus the held-input response), cost ``sum_k sum_j w_j E_j(k) +
    sum_i r_i u_i(k)^2``, from `scipy.linalg.solve_discrete_are`.
`closed_loop_check`
    The sampled closed loop of the plant (``NP`` modes, its own ``B1``,
    ``C1``, optional modal damping ``zeta``), the ``N``-mode observer as the
    observer node runs it and the controller, as one linear one-step map of
    ``x_k = (z_k, zbar_k[, u_k])``.  Its eigenvalues ``lambda`` give the
    decay rates ``log|lambda| / dt``; each plant mode is matched to the two
    closed-loop eigenvalues in which it participates most (participation
    factors of the left and right eigenvectors) and judged against its
    open-loop rate ``-zeta omega_j``: damped, unchanged or destabilised.

Timing of the sampled loop (``delay``).  At ``t_k`` the plant publishes
``y_k = C1 z_k`` and the input ``u_k`` it holds over ``[t_k, t_k+1)``; the
observer folds ``y_k`` in and publishes the corrected estimate
``zbar_{k|k}`` (``sampled``: ``xibar + K_inj (y_k - C1 xibar)``; ``zoh``: the
estimate at ``t_k``, the sample being injected over the following step);
the controller answers ``c_k = -K zbar_{k|k}``.  The plant node applies a
command from its next sample on, so in the ROS loop ``u_{k+1} = c_k``
(``delay=1``, the default); ``delay=0`` is the ideal loop ``u_k = c_k``.
The observer propagates with the input the plant applied (the ``inputs``
topic), which is what the map uses.
"""

from dataclasses import dataclass, field
from typing import List, Optional, Tuple

from beam_observer.model.flow import ModalFlow
from beam_observer.model.observer import injection_matrix
from beam_observer.model.zoh import zoh_matrices
import numpy as np
import scipy.linalg

VERDICTS = ('damped', 'unchanged', 'destabilised')
# A decay rate change below this (1/s) is "unchanged": the energy of a mode
# moves by under 1 % over 100 s (exp(2 * 5e-5 * 100) = 1.010), which no run of
# the demo (60 s) can tell from zero; it is also many decades above the
# eigenvalue rounding (reported per mode as `rate_uncertainty`).
RATE_TOLERANCE = 5e-5
METHODS = ('sampled', 'zoh')


class ControlDesignError(ValueError):
    """A controller design or closed-loop check refused, in the function's own argument names."""


def _positive_dt(dt):
    try:
        dt = float(dt)
    except (TypeError, ValueError):
        raise ControlDesignError(f'dt = {dt!r}: expected a finite number > 0 (s)') from None
    if not (np.isfinite(dt) and dt > 0):
        raise ControlDesignError(f'dt = {dt!r}: expected a finite number > 0 (s)')
    return dt


def _weights(name, value, n, allow_zero):
    """Return `value` (a scalar or `n` numbers) as an array of length `n`, else raise."""
    what = 'finite and >= 0' if allow_zero else 'finite and > 0'
    try:
        w = np.array(value, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise ControlDesignError(f'{name} = {str(value)[:80]}: expected one number or {n}, '
                                 f'each {what}') from None
    if w.size == 1:
        w = np.full(n, w[0])
    if w.size != n:
        raise ControlDesignError(f'{name}: expected one number or {n}, got {w.size}')
    bad = ~np.isfinite(w) | ((w < 0) if allow_zero else (w <= 0))
    if np.any(bad):
        i = int(np.flatnonzero(bad)[0])
        raise ControlDesignError(f'{name}[{i}] = {float(w[i])!r}: expected each {what}')
    return w


def discretise(system, dt):
    """
    Exact zero-order-hold discretisation of ``linsys`` (`ModalFlow`) at step `dt`.

    Parameters
    ----------
    system : ModalSystem
        ``N`` modes, ``k + 1`` inputs.
    dt : float
        Step (s).

    Returns
    -------
    phi : ndarray, shape (2N, 2N)
        ``exp(A dt)`` in the order ``(xi, eta)``.
    gam : ndarray, shape (2N, k + 1)
        ``int_0^dt exp(A s) ds B``.

    """
    flow = ModalFlow(system.omega, system.b1, dt)
    n = system.n_modes
    phi = np.zeros((2 * n, 2 * n))
    idx = np.arange(n)
    phi[idx, idx] = flow.cos
    phi[idx, n + idx] = flow.sin
    phi[n + idx, idx] = -flow.sin
    phi[n + idx, n + idx] = flow.cos
    return phi, np.vstack([flow.input_xi, flow.input_eta])


def damped_discretise(system, dt, damping_ratio=0.0):
    """
    `discretise` with modal damping ``2 zeta omega_j`` (`beam_observer.model.plant.DampedFlow`).

    ``zeta = 0`` gives `discretise` itself.
    """
    if damping_ratio == 0:
        return discretise(system, dt)
    from beam_observer.model.plant import DampedFlow
    flow = DampedFlow(system.omega, system.b1, dt, damping_ratio)
    n = system.n_modes
    phi = np.zeros((2 * n, 2 * n))
    idx = np.arange(n)
    phi[idx, idx] = flow.m11
    phi[idx, n + idx] = flow.m12
    phi[n + idx, idx] = flow.m21
    phi[n + idx, n + idx] = flow.m22
    return phi, np.vstack([flow.input_xi, flow.input_eta])


def design_lqr(system, dt, mode_weights, input_weights) -> np.ndarray:
    """
    Discrete LQR gain ``K`` on the observer's ``N``-mode model at the sample period.

    Minimises ``sum_k (sum_j w_j E_j(k) + sum_i r_i u_i(k)^2)`` with the
    modal energy ``E_j = (xi_j^2 + eta_j^2) / 2`` (module notes) for the
    exact zero-order-hold model ``z_{k+1} = Phi z_k + Gamma u_k``
    (`discretise`): ``Q = diag(w, w) / 2``, ``R = diag(r)``, ``P`` from
    `scipy.linalg.solve_discrete_are`, ``K = (R + Gamma^T P Gamma)^-1
    Gamma^T P Phi``.

    Parameters
    ----------
    system : ModalSystem
        The observer's model (``N`` modes).
    dt : float
        Sample period (s), finite and ``> 0``.
    mode_weights : float or sequence of float
        ``w_j`` per mode (one value: every mode), in 1/J, finite and ``>= 0``.
    input_weights : float or sequence of float
        ``r_i`` per input (body force in 1/N^2, then each patch in
        1/(N m)^2; one value: every input), finite and ``> 0``.

    Returns
    -------
    numpy.ndarray
        ``K``, shape ``(k + 1, 2N)``: ``u = -K @ zbar`` with ``zbar =
        (xibar, etabar)``.

    Raises
    ------
    ControlDesignError
        A bad argument, or a design that does not exist (a weighted mode no
        input reaches, so the Riccati equation has no stabilising solution)
        or does not stabilise the model.

    """
    dt = _positive_dt(dt)
    n, m = system.n_modes, system.n_inputs
    w = _weights('mode_weights', mode_weights, n, allow_zero=True)
    r = _weights('input_weights', input_weights, m, allow_zero=False)
    phi, gam = discretise(system, dt)
    q = np.diag(np.concatenate([w, w]) / 2.0)
    rm = np.diag(r)
    try:
        p = scipy.linalg.solve_discrete_are(phi, gam, q, rm)
    except (np.linalg.LinAlgError, ValueError) as err:
        reach = np.linalg.norm(system.b1, axis=1)
        weak = int(np.argmin(reach))
        raise ControlDesignError(
            f'no LQR design for these mode_weights at dt = {dt:g} s ({str(err)[:120]}); '
            f'the input reaches mode_{weak + 1} least (|B1 row| = {reach[weak]:.2g})') from None
    k = np.linalg.solve(rm + gam.T @ p @ gam, gam.T @ p @ phi)
    if not np.all(np.isfinite(k)):
        raise ControlDesignError('the LQR gain is not finite: scale mode_weights and '
                                 'input_weights closer to each other')
    rho = float(np.max(np.abs(np.linalg.eigvals(phi - gam @ k))))
    if w.min() > 0 and not rho < 1.0:
        raise ControlDesignError(f'the LQR design does not stabilise the {n}-mode model at '
                                 f'dt = {dt:g} s (spectral radius {rho:.12g})')
    return k


@dataclass
class ModeVerdict:
    """
    What the closed loop does to one plant mode.

    Attributes
    ----------
    mode : int
        Plant mode index ``j`` (1-based).
    verdict : str
        ``damped``, ``unchanged`` or ``destabilised`` (`VERDICTS`).
    open_loop_rate, closed_loop_rate : float
        Decay rates (1/s, ``< 0`` decays): ``-zeta omega_j`` and the slower
        of the two closed-loop eigenvalues matched to the mode.
    participation : float
        The mode's participation factor in those eigenvalues (1: purely
        this mode; small: the match is loose).
    rate_uncertainty : float
        First-order rounding bound of `closed_loop_rate` (1/s).

    """

    mode: int
    verdict: str
    open_loop_rate: float
    closed_loop_rate: float
    participation: float = 1.0
    rate_uncertainty: float = 0.0

    def __iter__(self):
        """Unpack as ``(mode, verdict, open_loop_rate, closed_loop_rate)``."""
        return iter((self.mode, self.verdict, self.open_loop_rate, self.closed_loop_rate))

    def __getitem__(self, i):
        """Index like the tuple ``(mode, verdict, open_loop_rate, closed_loop_rate)``."""
        return tuple(self)[i]


@dataclass
class ClosedLoopReport:
    """
    The closed-loop check's findings (`closed_loop_check`).

    Attributes
    ----------
    spectral_abscissa : float
        ``max log|lambda| / dt`` over every closed-loop eigenvalue (1/s):
        minus the slowest decay rate (``> 0``: something grows).
    stable : bool
        No eigenvalue grows faster than `tolerance` (a lossless plant's
        modes the controller does not reach stay neutral, rate ~ 0: stable
        in this sense, not asymptotically).
    per_mode : list of ModeVerdict
        One per plant mode, in order; each unpacks as ``(mode, verdict,
        open_loop_rate, closed_loop_rate)``.
    tolerance : float
        The rate change (1/s) below which a mode is ``unchanged``.
    dt, n_modes, plant_modes, delay, damping_ratio, method
        What was checked.
    eigenvalues : ndarray
        The closed-loop map's eigenvalues.

    """

    spectral_abscissa: float
    stable: bool
    per_mode: List[ModeVerdict]
    tolerance: float
    dt: float
    n_modes: int
    plant_modes: int
    delay: int
    damping_ratio: float
    method: str
    eigenvalues: np.ndarray = field(repr=False, default=None)

    def modes_with(self, verdict):
        """Plant mode indices (1-based) with `verdict`."""
        return [v.mode for v in self.per_mode if v.verdict == verdict]

    @property
    def growing(self):
        """Plant modes whose closed-loop rate is above `tolerance` (they grow)."""
        return [v.mode for v in self.per_mode if v.closed_loop_rate > self.tolerance]

    def summary(self, table=True):
        """
        Human-readable findings: the abscissa, the verdict counts, a table per mode.

        Parameters
        ----------
        table : bool
            Add one line per plant mode.

        """
        counts = ', '.join(f'{len(self.modes_with(v))} {v}' for v in VERDICTS)
        lines = [
            f'closed loop: N = {self.n_modes} observer modes, {self.plant_modes} plant modes, '
            f'{self.method} observer, dt = {self.dt:g} s, delay = {self.delay} sample(s), '
            f'zeta = {self.damping_ratio:g}',
            f'spectral abscissa {self.spectral_abscissa:.6g} 1/s (slowest decay rate '
            f'{-self.spectral_abscissa:.6g} 1/s): {"stable" if self.stable else "UNSTABLE"}',
            f'plant modes: {counts} (tolerance {self.tolerance:g} 1/s)']
        bad = self.modes_with('destabilised')
        if bad:
            lines.append('destabilised: ' + ', '.join(f'mode_{j}' for j in bad[:20])
                         + (' ...' if len(bad) > 20 else ''))
        if table:
            lines.append(f'{"mode":>5} {"open loop 1/s":>14} {"closed loop 1/s":>16} '
                         f'{"particip.":>9}  verdict')
            for v in self.per_mode:
                lines.append(f'{v.mode:5d} {v.open_loop_rate:14.6g} {v.closed_loop_rate:16.6g} '
                             f'{v.participation:9.3f}  {v.verdict}')
        return '\n'.join(lines)


def closed_loop_matrix(observer_system, plant_system, gains, K, dt, method='sampled',
                       delay=1, damping_ratio=0.0):
    """
    Build the one-step map of the sampled closed loop (plant, observer, ``u = -K zbar``).

    State ``x_k = (z_k, zbar_k)`` (``delay=0``) or ``(z_k, zbar_k, u_k)``
    (``delay=1``), ``z`` the plant's ``(xi, eta)`` over its ``NP`` modes,
    ``zbar`` the observer's over ``N`` (module notes for the timing).
    Arguments as `closed_loop_check`.

    Returns
    -------
    ndarray, shape (2NP + 2N [+ k + 1],) * 2

    """
    dt = _positive_dt(dt)
    if method not in METHODS:
        raise ControlDesignError(f'method = {method!r}: expected one of {", ".join(METHODS)}')
    if delay not in (0, 1):
        raise ControlDesignError(f'delay = {delay!r}: expected 0 or 1 sample')
    zeta = float(damping_ratio)
    if not (np.isfinite(zeta) and 0 <= zeta < 1):
        raise ControlDesignError(f'damping_ratio = {damping_ratio!r}: expected 0 <= '
                                 'damping_ratio < 1')
    n, npl, m = observer_system.n_modes, plant_system.n_modes, observer_system.n_inputs
    if plant_system.n_inputs != m or plant_system.n_outputs != observer_system.n_outputs:
        raise ControlDesignError('plant_system and observer_system differ in their inputs or '
                                 'outputs')
    K = np.asarray(K, dtype=float)
    if K.shape != (m, 2 * n) or not np.all(np.isfinite(K)):
        raise ControlDesignError(f'K: expected {m} x {2 * n} finite values, got shape '
                                 f'{K.shape}')
    gamma = np.array(gains, dtype=float).reshape(-1)
    if gamma.size != observer_system.n_outputs or not np.all(np.isfinite(gamma) & (gamma > 0)):
        raise ControlDesignError(f'gains: expected {observer_system.n_outputs} finite numbers '
                                 f'> 0, got {str(gains)[:80]}')
    phi_p, gam_p = damped_discretise(plant_system, dt, zeta)
    cp = plant_system.c_matrix()                          # y_k = Cp z_k
    c = observer_system.c_matrix()
    if method == 'sampled':
        # zbar_{k|k} = (I - Kc C) zbar_k + Kc y_k, then zbar_{k+1} = R zbar_{k|k} + G u_k
        kin = np.vstack([injection_matrix(observer_system.c1, gamma, dt),
                         np.zeros((n, observer_system.n_outputs))])
        corr_z = np.eye(2 * n) - kin @ c                  # on zbar_k
        corr_y = kin                                      # on y_k
        rot, gam_o = discretise(observer_system, dt)
        step_z, step_y = rot @ corr_z, rot @ corr_y
    else:
        # published zbar_k; zbar_{k+1} = Phi zbar_k + Gu u_k + Gy y_k
        corr_z, corr_y = np.eye(2 * n), np.zeros((2 * n, observer_system.n_outputs))
        step_z, gam_o, step_y = zoh_matrices(observer_system, gamma, dt)
    # the command c_k = -K zbar_{k|k} = -K corr_z zbar_k - K corr_y Cp z_k
    cmd_z, cmd_p = -K @ corr_z, -K @ corr_y @ cp
    np2, n2 = 2 * npl, 2 * n
    size = np2 + n2 + (m if delay else 0)
    big = np.zeros((size, size))
    pz, oz = slice(0, np2), slice(np2, np2 + n2)
    big[pz, pz] = phi_p
    big[oz, pz] = step_y @ cp
    big[oz, oz] = step_z
    if delay:
        us = slice(np2 + n2, size)
        big[pz, us] = gam_p                               # u_k held over the step
        big[oz, us] = gam_o
        big[us, pz] = cmd_p                               # u_{k+1} = c_k
        big[us, oz] = cmd_z
    else:
        big[pz, pz] += gam_p @ cmd_p
        big[pz, oz] += gam_p @ cmd_z
        big[oz, pz] += gam_o @ cmd_p
        big[oz, oz] += gam_o @ cmd_z
    return big


def closed_loop_check(observer_system, plant_system, gains, K, dt, method='sampled', delay=1,
                      damping_ratio=0.0, tolerance=RATE_TOLERANCE) -> ClosedLoopReport:
    """
    Check the sampled closed loop of plant, observer and ``u = -K zbar`` against spillover.

    Parameters
    ----------
    observer_system : ModalSystem
        The observer's ``N``-mode model.
    plant_system : ModalSystem or FemSystem
        The plant, ``NP`` modes (its own beam; the same inputs and outputs).
    gains : sequence of float
        The observer's ``gamma_s``.
    K : ndarray, shape (k + 1, 2N)
        The controller (`design_lqr`), ``u = -K zbar``.
    dt : float
        Sample period (s).
    method : {'sampled', 'zoh'}
        The observer's method.
    delay : {1, 0}
        Samples between the estimate and the plant applying its command (1:
        the ROS loop; module notes).
    damping_ratio : float
        The plant's modal damping ``zeta`` (``0 <= zeta < 1``).
    tolerance : float
        Rate change (1/s) below which a mode is ``unchanged``
        (`RATE_TOLERANCE`).

    Returns
    -------
    ClosedLoopReport
        Per plant mode ``j``: ``damped`` if its closed-loop rate is below
        ``-zeta omega_j - tolerance``, ``destabilised`` if above
        ``-zeta omega_j + tolerance`` (the controller takes damping away;
        on the lossless plant the mode grows), else ``unchanged``.

    Raises
    ------
    ControlDesignError
        A bad argument.

    """
    dt = _positive_dt(dt)
    if not (np.isfinite(tolerance) and tolerance > 0):
        raise ControlDesignError(f'tolerance = {tolerance!r}: expected a finite number > 0')
    big = closed_loop_matrix(observer_system, plant_system, gains, K, dt, method, delay,
                             damping_ratio)
    lam, left, right = scipy.linalg.eig(big, left=True, right=True)
    with np.errstate(divide='ignore'):
        rates = np.log(np.abs(lam)) / dt
    abscissa = float(np.max(rates))
    # participation factors p[e, s] = |l_es r_es| / |l_e . r_e| (each row sums to >= 1)
    dots = np.abs(np.sum(left.conj() * right, axis=0))
    part = (np.abs(left.conj() * right) / np.where(dots > 0, dots, np.inf)).T
    npl = plant_system.n_modes
    mode_part = part[:, :npl] + part[:, npl:2 * npl]       # (n_eig, NP)
    # every plant mode takes two eigenvalues (a pair): an assignment on duplicated columns
    from scipy.optimize import linear_sum_assignment
    rows, cols = linear_sum_assignment(-np.hstack([mode_part, mode_part]))
    norm = float(np.linalg.norm(big, 2))
    eps = np.finfo(float).eps
    cond = 1.0 / np.where(dots > 0, dots, 1e-300)          # eigenvectors have unit norm
    with np.errstate(divide='ignore', invalid='ignore'):
        unc = eps * norm * cond / np.where(np.abs(lam) > 0, np.abs(lam), np.inf) / dt
    omega = np.asarray(plant_system.omega, dtype=float)
    zeta = float(damping_ratio)
    per_mode = []
    for j in range(npl):
        picked = rows[(cols == j) | (cols == j + npl)]
        e = picked[np.argmax(rates[picked])]
        ol = -zeta * omega[j]
        cl = float(rates[e])
        verdict = ('damped' if cl < ol - tolerance else
                   'destabilised' if cl > ol + tolerance else 'unchanged')
        per_mode.append(ModeVerdict(j + 1, verdict, ol, cl, float(mode_part[e, j]),
                                    float(unc[e])))
    return ClosedLoopReport(abscissa, abscissa <= tolerance, per_mode, float(tolerance), dt,
                            observer_system.n_modes, npl, int(delay), zeta, method, lam)


def modal_energies(xi, eta, modes=None) -> np.ndarray:
    """
    ``E_j = (xi_j^2 + eta_j^2) / 2`` (J) of the modes `modes` (0-based indices; default all).

    Parameters
    ----------
    xi, eta : ndarray
        The state's halves (last axis: modes).
    modes : sequence of int, optional
        Which modes.

    """
    xi, eta = np.asarray(xi), np.asarray(eta)
    if modes is not None:
        xi, eta = xi[..., modes], eta[..., modes]
    return 0.5 * (xi ** 2 + eta ** 2)


def simulate_closed_loop(plant, observer, K, n_steps, delay=1, disturbance=None,
                         limits=None, record: Optional[Tuple] = None):
    """
    Time-step plant, observer and controller (the classes, not the one-step map).

    Each step ``k``: ``y_k = plant.output()``; the observer folds it in and
    its estimate gives the command ``c_k = -K zbar_{k|k}`` (clipped to
    `limits`); the plant and the observer advance with the input ``u_k``
    (the command of step ``k - delay`` plus the disturbance at ``t_k``).

    Parameters
    ----------
    plant : ModalPlant
        The plant, at its initial state.
    observer : Observer
        At the plant's step.
    K : ndarray, shape (k + 1, 2N)
        The controller, ``c_k = -K zbar_{k|k}``.
    n_steps : int
        Steps to run.
    delay : {1, 0}
        Samples between the estimate and the plant applying its command.
    disturbance : callable, optional
        ``disturbance(t)`` -> input vector added to the command.
    limits : ndarray, optional
        ``|u_i| <= limits_i`` on the command plus disturbance (the plant clips).
    record : tuple of int, optional
        Plant mode indices (0-based) whose energies are recorded every step.

    Returns
    -------
    t : ndarray, shape (n_steps + 1,)
    energy : ndarray, shape (n_steps + 1,)
        ``sum_j E_j`` over the plant's modes.
    outputs : ndarray, shape (n_steps + 1, r)
        ``y`` (noise-free part unless the plant has noise).
    modes : ndarray, shape (n_steps + 1, len(record))
        The recorded modal energies (empty without `record`).
    clipped : int
        Steps at which the input was clipped.

    """
    m = observer.system.n_inputs
    record = () if record is None else tuple(record)
    t = np.empty(n_steps + 1)
    energy = np.empty(n_steps + 1)
    outs = np.empty((n_steps + 1, observer.system.n_outputs))
    modes = np.empty((n_steps + 1, len(record)))
    command = np.zeros(m)
    clipped = 0

    def total(cmd, time):
        nonlocal clipped
        u = cmd + (disturbance(time) if disturbance is not None else 0.0)
        if limits is not None and np.any(np.abs(u) > limits):
            clipped += 1
            u = np.clip(u, -limits, limits)
        return u

    for k in range(n_steps + 1):
        t[k] = plant.time
        energy[k] = 0.5 * plant.energy()
        if record:
            modes[k] = modal_energies(plant.xi, plant.eta, list(record))
        y = plant.output()
        outs[k] = y
        if k == n_steps:
            break
        observer.fold_in(y)
        c = -K @ observer.state
        if delay == 0:
            u = total(c, plant.time)
        else:
            u = total(command, plant.time)
            command = c
        observer.propagate(plant.dt, u)
        plant.step(u)
    return t, energy, outs, modes, clipped
