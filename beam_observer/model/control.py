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
    decay rates ``log|lambda| / dt``; each plant mode gets the slowest
    eigenvalue that shows in its free response (from the left and right
    eigenvectors, `mode_visibility`) and is judged against its open-loop
    rate ``-zeta omega_j``: damped, unchanged or destabilised.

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
# An eigenvalue decides a plant mode's verdict when it shows in the mode's free
# response with at least this fraction of the largest amplitude (`mode_visibility`):
# a component 1e-3 in amplitude is 1e-6 of the mode's energy.  A growing
# eigenvalue always counts for the mode it shows in most.
VISIBLE = 1e-3


# The default design (docs/control.md, "Default weights").  Modes 1-4 (3 to 52
# Hz, what a disturbance at the body excites most) weighted on their energy,
# 10 / J each, the other modes left alone (weight 0: a mode the controller does
# not act on cannot be driven unstable through its own estimate).  Inputs by
# Bryson's rule, r_i = rho_i / u_max_i^2 at the actuator limits (44.5 N shaker,
# 0.34 N m patch pair: settings.py, "the plant's actuators"), rho = 1 for the
# body force and 1e4 for the patches: a patch's modal coefficient W_j'(e_p) -
# W_j'(a_p) grows with the mode (the slope of W_j), so patch commands feed the
# residual modes most (spillover), and the shaker alone meets the goals.
DEFAULT_MODE_WEIGHTS = (10.0, 10.0, 10.0, 10.0)
DEFAULT_INPUT_RHO = (1.0, 1e4)
DEFAULT_LIMITS = (44.5, 0.34)


def default_input_weights(n_inputs=3, limits=DEFAULT_LIMITS, rho=DEFAULT_INPUT_RHO):
    """
    Bryson's rule ``r_i = rho_i / u_max_i^2``: body force first, then every patch.

    Parameters
    ----------
    n_inputs : int
        ``k + 1``.
    limits : sequence of float
        ``u_max``: the body force (N), then one value per patch or one for all (N m).
    rho : sequence of float
        The same for the relative weights.

    Returns
    -------
    numpy.ndarray, shape (n_inputs,)

    """
    def spread(values):
        values = list(values)
        return np.array((values + values[-1:] * n_inputs)[:n_inputs], dtype=float)
    return spread(rho) / spread(limits) ** 2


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


def _pad(mode_weights, n):
    """Pad a list shorter than `n` with zeros: it weights the first modes, the rest get 0."""
    try:
        w = np.array(mode_weights, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        return mode_weights
    if 1 < w.size < n:
        w = np.concatenate([w, np.zeros(n - w.size)])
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


def _modes_of(system, index):
    """Return `system` restricted to the modes `index` (0-based)."""
    from beam_observer.model.modal import ModalSystem
    return ModalSystem(system.omega[index], system.b1[index], system.c1[:, index],
                       system.output_model, system.output_names, system.input_names)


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
        ``w_j`` per mode, in 1/J, finite and ``>= 0``, at least one ``> 0``:
        one value weights every mode, a list of ``2 .. N`` values the first
        modes (the rest get 0); `DEFAULT_MODE_WEIGHTS`.  A mode of weight 0
        is left out of the design: its columns of ``K`` are zero.
    input_weights : float or sequence of float
        ``r_i`` per input (body force in 1/N^2, then each patch in
        1/(N m)^2; one value: every input), finite and ``> 0``;
        `default_input_weights`.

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
    w = _pad(mode_weights, n)
    w = _weights('mode_weights', w, n, allow_zero=True)
    r = _weights('input_weights', input_weights, m, allow_zero=False)
    if not np.any(w > 0):
        raise ControlDesignError('mode_weights: expected at least one weight > 0')
    # Modes of weight 0 are left out of the Riccati equation: their columns of
    # K are zero, the controller leaves them alone (and a lossless mode nobody
    # weights has no stabilising Riccati solution to ask for).
    on = np.flatnonzero(w > 0)
    sub = system.truncated(n) if on.size == n else _modes_of(system, on)
    phi, gam = discretise(sub, dt)
    q = np.diag(np.concatenate([w[on], w[on]]) / 2.0)
    rm = np.diag(r)
    try:
        p = scipy.linalg.solve_discrete_are(phi, gam, q, rm)
    except (np.linalg.LinAlgError, ValueError) as err:
        reach = np.linalg.norm(sub.b1, axis=1)
        weak = int(np.argmin(reach))
        raise ControlDesignError(
            f'no LQR design for these mode_weights at dt = {dt:g} s ({str(err)[:120]}); '
            f'the input reaches mode_{on[weak] + 1} least (|B1 row| = {reach[weak]:.2g})'
        ) from None
    k_on = np.linalg.solve(rm + gam.T @ p @ gam, gam.T @ p @ phi)
    if not np.all(np.isfinite(k_on)):
        raise ControlDesignError('the LQR gain is not finite: scale mode_weights and '
                                 'input_weights closer to each other')
    rho = float(np.max(np.abs(np.linalg.eigvals(phi - gam @ k_on))))
    if not rho < 1.0:
        raise ControlDesignError(f'the LQR design does not stabilise the weighted modes at '
                                 f'dt = {dt:g} s (spectral radius {rho:.12g})')
    k = np.zeros((m, 2 * n))
    k[:, on] = k_on[:, :on.size]
    k[:, n + on] = k_on[:, on.size:]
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
        Decay rates (1/s, ``< 0`` decays): ``-zeta omega_j`` and the slowest
        closed-loop eigenvalue that shows in the mode's free response
        (`mode_visibility`, `VISIBLE`).
    participation : float
        How much that eigenvalue shows in the mode, relative to the one
        that shows most (1: it is the mode's own).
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
    def less_damped(self):
        """Plant modes decaying more slowly than in open loop by more than `tolerance`."""
        return [v.mode for v in self.per_mode
                if v.closed_loop_rate > v.open_loop_rate + self.tolerance]

    @property
    def growing(self):
        """Plant modes whose closed-loop rate is above `tolerance` (they grow)."""
        return [v.mode for v in self.per_mode if v.closed_loop_rate > self.tolerance]

    def one_line(self):
        """
        Return the findings in one line (a node's start-up log, a refusal).

        E.g. ``closed loop vs 100 plant modes (zeta 0): UNSTABLE, 46 modes grow,
        fastest mode_31 at +0.135 1/s; 41 damped, 13 unchanged, 46 destabilised``.
        """
        counts = ', '.join(f'{len(self.modes_with(v))} {v}' for v in VERDICTS)
        head = (f'closed loop vs {self.plant_modes} plant modes (N = {self.n_modes}, '
                f'zeta {self.damping_ratio:g}, delay {self.delay}): ')
        if self.stable:
            return (head + f'stable, slowest decay rate {-self.spectral_abscissa:.4g} 1/s; '
                    + counts)
        own = [v for v in self.per_mode if v.participation == 1.0
               and v.closed_loop_rate >= self.spectral_abscissa - 1e-12]
        fastest = f', fastest mode_{own[0].mode}' if own else ''
        return (head + f'UNSTABLE, {len(self.growing)} modes grow{fastest} at '
                f'{self.spectral_abscissa:+.4g} 1/s; ' + counts)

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
    cp = np.hstack([plant_system.c1, np.zeros_like(plant_system.c1)])   # y_k = Cp z_k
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


def mode_visibility(left, right, n_plant):
    """
    How much each eigenvalue shows in the free response of each plant mode.

    For plant mode ``j`` started alone (``xi_j`` or ``eta_j`` = 1, everything
    else, the observer included, at zero: the observer does not know the
    start), the response is ``sum_e a_e lambda_e^k r_e`` with ``a_e = l_e^H
    x_0 / l_e^H r_e``; ``vis[e, j] = max_s |l_e[s]| |r_e[j]| / |l_e^H r_e|``
    over the two start states ``s``, ``|r_e[j]|`` the norm of ``r_e`` over
    ``(xi_j, eta_j)``.  Exact zero for an eigenvalue the mode cannot see
    (an open-loop observer eigenvalue).

    Parameters
    ----------
    left, right : ndarray, shape (n, n)
        Left and right eigenvectors as `scipy.linalg.eig` returns them.
    n_plant : int
        ``NP``; the plant's states come first, ``(xi, eta)``.

    Returns
    -------
    ndarray, shape (n, NP)

    """
    dots = np.abs(np.sum(left.conj() * right, axis=0))
    lp = np.maximum(np.abs(left[:n_plant]), np.abs(left[n_plant:2 * n_plant]))
    rp = np.hypot(np.abs(right[:n_plant]), np.abs(right[n_plant:2 * n_plant]))
    return (lp * rp / np.where(dots > 0, dots, np.inf)[None, :]).T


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
        ``tolerance`` (it grows), else ``unchanged`` (on a damped plant this
        includes a mode left decaying more slowly than in open loop: see
        `ClosedLoopReport.less_damped`).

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
    npl = plant_system.n_modes
    vis = mode_visibility(left, right, npl)                 # (n_eig, NP)
    dots = np.abs(np.sum(left.conj() * right, axis=0))
    norm = float(np.linalg.norm(big, 2))
    eps = np.finfo(float).eps
    with np.errstate(divide='ignore', invalid='ignore'):
        # first-order eigenvalue error eps ||M|| / |l^H r| (unit vectors), as a rate
        unc = eps * norm / np.where(dots > 0, dots, 1e-300) \
            / np.where(np.abs(lam) > 0, np.abs(lam), np.inf) / dt
    top = vis.max(axis=0)
    shows = vis >= VISIBLE * np.where(top > 0, top, np.inf)[None, :]
    # a growing eigenvalue always counts for the plant mode it shows in most
    for e in np.flatnonzero(rates > tolerance):
        shows[e, int(np.argmax(vis[e]))] = True
    omega = np.asarray(plant_system.omega, dtype=float)
    zeta = float(damping_ratio)
    per_mode = []
    for j in range(npl):
        picked = np.flatnonzero(shows[:, j])
        e = picked[np.argmax(rates[picked])]
        ol = -zeta * omega[j]
        cl = float(rates[e])
        verdict = ('damped' if cl < ol - tolerance else
                   'destabilised' if cl > max(ol, 0.0) + tolerance else 'unchanged')
        per_mode.append(ModeVerdict(j + 1, verdict, ol, cl,
                                    float(vis[e, j] / top[j]) if top[j] > 0 else 0.0,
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


# -- the offline study: energy decay and disturbance rejection (docs/control.md) ----------
def body_displacement(system, xi):
    """``w(l0) = sum_j W_j(l0) xi_j / omega_j`` (m), with ``W_j(l0) = b_j0`` (`B1` column 0)."""
    return np.dot(np.asarray(xi) / system.omega, system.b1[:, 0])


def _free_and_forced(plant_system, observer_system, gains, K, dt, limits, zeta, times,
                     sine, sine_seconds, record_modes):
    """One controller: free vibration (energies of `record_modes` at `times`) and the sine."""
    from beam_observer.model.observer import Observer
    from beam_observer.model.plant import ModalPlant
    from beam_observer.model.spillover import paper_start
    steps = int(round(max(times) / dt))
    plant = ModalPlant(plant_system, dt, paper_start(plant_system.omega), damping_ratio=zeta)
    obs = Observer(observer_system, gains, dt)
    t, energy, _, modes, clipped = simulate_closed_loop(plant, obs, K, steps, limits=limits,
                                                        record=record_modes)
    at = [int(round(x / dt)) for x in times]
    free = {'energy_modes': [float(modes[i].sum()) for i in at],
            'energy_total': [float(energy[i]) for i in at], 'clipped_free': clipped,
            't': t, 'modes_energy': modes.sum(axis=1)}
    plant = ModalPlant(plant_system, dt, None, damping_ratio=zeta)
    obs = Observer(observer_system, gains, dt)
    n = int(round(sine_seconds / dt))
    w = np.empty(n)
    command = np.zeros(observer_system.n_inputs)
    peak = np.zeros(observer_system.n_inputs)
    clipped = 0
    for k in range(n):
        w[k] = body_displacement(plant_system, plant.xi)
        obs.fold_in(plant.output())
        c = -K @ obs.state
        u = command.copy()
        u[sine.channel] += sine(plant.time)
        peak = np.maximum(peak, np.abs(command))
        if np.any(np.abs(u) > limits):
            clipped += 1
            u = np.clip(u, -limits, limits)
        obs.propagate(dt, u)
        plant.step(u)
        command = c
    free.update(rms=float(np.sqrt(np.mean(w ** 2))), peak_command=peak.tolist(),
                clipped_sine=clipped, w=w)
    return free


def control_study(settings, modes=(6, 16, 40), plant_modes=100, mode_weights=None,
                  input_weights=None, damping_ratio=0.0, times=(0.0, 1.0, 2.0),
                  sine_seconds=10.0, record_modes=(0, 1, 2, 3)):
    """
    Energy-decay and disturbance-rejection table, open vs closed loop, per ``N``.

    Free vibration from the paper's start (`beam_observer.model.spillover.paper_start`
    on every plant mode, the observer at zero): the energy of plant modes
    `record_modes` (default 1-4) at `times`.  Forced: ``plant.input`` (the
    default 2 Hz, 1 N sine on the body force) from rest, RMS of the body
    displacement ``w(l0)`` over `sine_seconds`.  Open loop: ``K = 0``.  The
    loop is `simulate_closed_loop` (the classes, one-sample delay, inputs
    clipped at ``plant.input_limits``), the prediction `closed_loop_check`.

    Parameters
    ----------
    settings : Settings
        The beam, ``observer.gains``, ``observer.rate``, ``plant.input*``.
    modes : sequence of int
        Observer sizes ``N``.
    plant_modes : int
        ``NP``.
    mode_weights, input_weights
        As `design_lqr`; default `DEFAULT_MODE_WEIGHTS` and
        `default_input_weights` at the plant's limits.
    damping_ratio : float
        The plant's ``zeta``.
    times : sequence of float
        s, where the free energies are reported.
    sine_seconds : float
        s, length of the forced run.
    record_modes : sequence of int
        0-based plant modes whose energy is summed.

    Returns
    -------
    list of dict
        One row per ``N``: ``modes``, the check (``abscissa``, ``growing``,
        ``destabilised``, ``rates``: the closed-loop rates of the recorded
        modes), ``open``/``closed`` (``energy_modes`` at `times`, ``rms``,
        ``peak_command``, clipped counts, the time series), ``K``.

    """
    from beam_observer.model.plant import input_vector  # noqa: F401 (the plant's own signal)
    from beam_observer.settings import input_limits
    dt = 1.0 / settings['observer.rate']
    limits = input_limits(settings)
    plant_system = settings.plant_system(plant_modes)
    sine = settings.input_signal()
    mw = DEFAULT_MODE_WEIGHTS if mode_weights is None else mode_weights
    iw = default_input_weights(plant_system.n_inputs, limits.tolist()) \
        if input_weights is None else input_weights
    rows = []
    for n in modes:
        observer_system = settings.system(n)
        k = design_lqr(observer_system, dt, mw, iw)
        report = closed_loop_check(observer_system, plant_system, settings.gains, k, dt,
                                   damping_ratio=damping_ratio)
        own = [v for v in report.per_mode if v.participation == 1.0
               and v.closed_loop_rate >= report.spectral_abscissa - 1e-12]
        row = {'modes': n, 'plant_modes': plant_modes, 'dt': dt, 'zeta': damping_ratio,
               'abscissa': report.spectral_abscissa, 'stable': report.stable,
               'fastest': own[0].mode if own else None,
               'growing': report.growing, 'destabilised': report.modes_with('destabilised'),
               'rates': [report.per_mode[j].closed_loop_rate for j in record_modes], 'K': k,
               'report': report}
        for label, gain in (('open', np.zeros_like(k)), ('closed', k)):
            row[label] = _free_and_forced(plant_system, observer_system, settings.gains, gain,
                                          dt, limits, damping_ratio, times, sine,
                                          sine_seconds, record_modes)
        rows.append(row)
    return rows


def minimum_damping(observer_system, plant_system, gains, K, dt, high=0.05, steps=12):
    """
    Smallest plant damping ratio ``zeta`` at which no closed-loop mode grows (bisection).

    Returns ``0.0`` if the lossless loop is already stable and ``inf`` if
    even `high` is not enough; otherwise an upper bound within a factor
    ``(high / 1e-7) ** (1 / 2 ** steps)`` (geometric bisection on ``[1e-7,
    high]``).
    """
    def grows(zeta):
        return bool(closed_loop_check(observer_system, plant_system, gains, K, dt,
                                      damping_ratio=zeta).growing)
    if not grows(0.0):
        return 0.0
    if grows(high):
        return float('inf')
    lo, hi = 1e-7, high
    for _ in range(steps):
        mid = np.sqrt(lo * hi)
        if grows(mid):
            lo = mid
        else:
            hi = mid
    return float(hi)


def study_table(rows, times=(0.0, 1.0, 2.0)):
    """
    Format `control_study` rows as the energy-decay table (Markdown lines).

    Columns: ``N``, the check (spectral abscissa, growing plant modes, the
    smallest damping ratio that stops the growth when present in the row),
    the energy of plant modes 1-4 at `times` open and closed, the decay
    factor at the last time, the RMS body displacement under the sine open
    and closed and their ratio, the peak commands.
    """
    head = ('| N | zeta | abscissa 1/s | growing modes | zeta_min | '
            + ' | '.join(f'E1-4 open {t:g} s' for t in times) + ' | '
            + ' | '.join(f'E1-4 closed {t:g} s' for t in times)
            + ' | fall | RMS w(l0) open (m) | closed (m) | ratio | peak command (N, N m) |')
    lines = [head, '|' + '---|' * (head.count('|') - 1)]
    for r in rows:
        o, c = r['open'], r['closed']
        growing = r['growing']
        grow_text = f'{len(growing)} (fastest: mode_{r["fastest"]})' if growing and \
            r.get('fastest') else str(len(growing))
        zmin = r.get('zeta_min')
        ztext = '-' if zmin is None else f'{zmin:.2g}'
        lines.append(
            f'| {r["modes"]} | {r["zeta"]:g} | {r["abscissa"]:.4g} | {grow_text} | {ztext} | '
            + ' | '.join(f'{x:.3g}' for x in o['energy_modes']) + ' | '
            + ' | '.join(f'{x:.3g}' for x in c['energy_modes'])
            + f' | {c["energy_modes"][0] / c["energy_modes"][-1]:.3g}x'
            + f' | {o["rms"]:.3g} | {c["rms"]:.3g} | {o["rms"] / c["rms"]:.3g}x | '
            + ', '.join(f'{x:.3g}' for x in c['peak_command']) + ' |')
    return lines


def plot_control_study(path, rows, title=''):
    """
    Plot `control_study` rows: modes 1-4 energy against time, the body under the sine.

    Left: ``E_1 + .. + E_4`` (J, log) open (dashed) and closed (solid) per
    ``N``.  Right: ``w(l0)`` (mm) under the sine, open and closed, for each ``N``.
    """
    from beam_observer.figures import pyplot
    plt = pyplot()
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(13, 4.6))
    for i, r in enumerate(rows):
        color = f'C{i}'
        for label, style in (('open', '--'), ('closed', '-')):
            d = r[label]
            if label == 'open' and i > 0:
                continue
            ax1.semilogy(d['t'], d['modes_energy'], style, color='k' if label == 'open' else
                         color, label='open loop' if label == 'open' else f'closed, N = '
                         f'{r["modes"]}')
            ts = np.arange(d['w'].size) * r['dt']
            if label == 'open' or d['rms'] < r['open']['rms']:
                ax2.plot(ts, 1e3 * d['w'], style, color='k' if label == 'open' else color,
                         lw=0.8, label='open loop' if label == 'open' else
                         f'closed, N = {r["modes"]} (RMS / {r["open"]["rms"] / d["rms"]:.3g})')
    ax1.set_xlabel('t (s)')
    ax1.set_ylabel('energy of plant modes 1-4 (J)')
    ax1.set_title('free vibration from the paper start')
    ax1.grid(True, which='both', alpha=0.3)
    ax1.legend(fontsize=8)
    ax2.set_xlabel('t (s)')
    ax2.set_ylabel('body displacement w(l0) (mm)')
    ax2.set_title('sine on the body force (a loop worse than open is left out)')
    ax2.grid(True, alpha=0.3)
    ax2.legend(fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_long_run(path, settings, modes=16, plant_modes=100, zetas=(0.0, 0.002), seconds=60.0,
                  mode_weights=None, input_weights=None):
    """
    Plot a long free run: energy of plant modes 1-4 and of the modes beyond ``N``.

    One closed loop per damping ratio in `zetas` (default design unless
    weights are given), from the paper's start; the spillover growth on the
    lossless plant shows in the modes beyond ``N``.

    Returns
    -------
    dict
        Per zeta: ``t``, ``low`` (modes 1-4) and ``high`` (modes ``> N``), J.

    """
    from beam_observer.figures import pyplot
    from beam_observer.model.observer import Observer
    from beam_observer.model.plant import ModalPlant
    from beam_observer.model.spillover import paper_start
    from beam_observer.settings import input_limits
    dt = 1.0 / settings['observer.rate']
    plant_system = settings.plant_system(plant_modes)
    observer_system = settings.system(modes)
    limits = input_limits(settings)
    iw = default_input_weights(plant_system.n_inputs, limits.tolist()) \
        if input_weights is None else input_weights
    k = design_lqr(observer_system, dt, DEFAULT_MODE_WEIGHTS if mode_weights is None
                   else mode_weights, iw)
    out = {}
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(8, 4.6))
    every = max(1, int(round(0.01 / dt)))
    for i, zeta in enumerate(zetas):
        plant = ModalPlant(plant_system, dt, paper_start(plant_system.omega),
                           damping_ratio=zeta)
        t, _, _, energies, _ = simulate_closed_loop(
            plant, Observer(observer_system, settings.gains, dt), k,
            int(round(seconds / dt)), limits=limits, record=range(plant_modes))
        low, high = energies[:, :4].sum(axis=1), energies[:, modes:].sum(axis=1)
        out[zeta] = {'t': t, 'low': low, 'high': high}
        ax.semilogy(t[::every], low[::every], '-', color=f'C{i}',
                    label=f'modes 1-4, zeta = {zeta:g}')
        ax.semilogy(t[::every], high[::every], '--', color=f'C{i}',
                    label=f'modes {modes + 1}-{plant_modes}, zeta = {zeta:g}')
    ax.set_xlabel('t (s)')
    ax.set_ylabel('energy (J)')
    ax.set_title(f'closed loop, N = {modes}, {plant_modes}-mode plant: spillover')
    ax.grid(True, which='both', alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return out
