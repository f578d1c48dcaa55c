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
sum E_j``, as `beam_observer.core.plant.ModalPlant.energy` says).

`design_lqr`
    The discrete LQR on the exact zero-order-hold discretisation of the
    ``N``-mode model ``linsys`` at the sample period ``dt`` (the flow of
    `beam_observer.core.flow.ModalFlow`: a rotation by ``omega_j dt`` per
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
(``delay=1``, the default); ``delay=0`` is the ideal loop ``u_k = c_k``.  A
command that reaches the plant later is applied ``d`` samples after its
output, ``u_k = c_{k-d}`` (``delay=d``, any integer ``d >= 0``): the map
then carries a delay line of the ``d`` commands issued but not yet applied,
``(u_k = c_{k-d}, c_{k-d+1}, .., c_{k-1})`` (for ``d = 1`` just ``u_k``).
The observer propagates with the input the plant applied (the ``inputs``
topic), which is what the map uses.
"""

from dataclasses import dataclass, field
from typing import List

from beam_observer.core.flow import ModalFlow
from beam_observer.core.observer import injection_matrix
from beam_observer.core.zoh import zoh_matrices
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
    `discretise` with modal damping ``2 zeta omega_j`` (`beam_observer.core.plant.DampedFlow`).

    ``zeta = 0`` gives `discretise` itself.
    """
    if damping_ratio == 0:
        return discretise(system, dt)
    from beam_observer.core.plant import DampedFlow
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
    from beam_observer.core.modal import ModalSystem
    return ModalSystem(system.omega[index], system.b1[index], system.c1[:, index],
                       system.output_model, system.output_names, system.input_names)


def design_lqr(system, dt, mode_weights, input_weights, damping_ratio=0.0) -> np.ndarray:
    """
    Discrete LQR gain ``K`` on the observer's ``N``-mode model at the sample period.

    Minimises ``sum_k (sum_j w_j E_j(k) + sum_i r_i u_i(k)^2)`` with the
    modal energy ``E_j = (xi_j^2 + eta_j^2) / 2`` (module notes) for the
    exact zero-order-hold model ``z_{k+1} = Phi z_k + Gamma u_k``
    (`discretise`, or `damped_discretise` with the model's modal damping):
    ``Q = diag(w, w) / 2``, ``R = diag(r)``, ``P`` from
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
    damping_ratio : float
        The model's modal damping ``zeta`` (``beam.damping_ratio``; 0: the
        paper's lossless beam), ``0 <= zeta < 1``.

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
    zeta = _damping(damping_ratio)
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
    phi, gam = damped_discretise(sub, dt, zeta)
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


def _damping(damping_ratio):
    """Return `damping_ratio` as a float in ``[0, 1)``, else raise."""
    zeta = float(damping_ratio)
    if not (np.isfinite(zeta) and 0 <= zeta < 1):
        raise ControlDesignError(f'damping_ratio = {damping_ratio!r}: expected 0 <= '
                                 'damping_ratio < 1')
    return zeta


def closed_loop_matrix(observer_system, plant_system, gains, K, dt, method='sampled',
                       delay=1, damping_ratio=0.0, model_damping_ratio=0.0):
    """
    Build the one-step map of the sampled closed loop (plant, observer, ``u = -K zbar``).

    State ``x_k = (z_k, zbar_k)`` (``delay=0``), ``(z_k, zbar_k, u_k)``
    (``delay=1``) or ``(z_k, zbar_k, c_{k-d}, .., c_{k-1})`` (``delay=d``:
    ``u_k = c_{k-d}`` first, then the commands still on their way, oldest
    first), ``z`` the plant's ``(xi, eta)`` over its ``NP`` modes, ``zbar``
    the observer's over ``N`` (module notes for the timing).  Arguments as
    `closed_loop_check`.

    Returns
    -------
    ndarray, shape (2NP + 2N + d (k + 1),) * 2

    """
    dt = _positive_dt(dt)
    if method not in METHODS:
        raise ControlDesignError(f'method = {method!r}: expected one of {", ".join(METHODS)}')
    delay = _delay(delay)
    zeta = _damping(damping_ratio)
    zeta_model = _damping(model_damping_ratio)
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
        rot, gam_o = damped_discretise(observer_system, dt, zeta_model)
        step_z, step_y = rot @ corr_z, rot @ corr_y
    else:
        # published zbar_k; zbar_{k+1} = Phi zbar_k + Gu u_k + Gy y_k
        corr_z, corr_y = np.eye(2 * n), np.zeros((2 * n, observer_system.n_outputs))
        step_z, gam_o, step_y = zoh_matrices(observer_system, gamma, dt, zeta_model)
    # the command c_k = -K zbar_{k|k} = -K corr_z zbar_k - K corr_y Cp z_k
    cmd_z, cmd_p = -K @ corr_z, -K @ corr_y @ cp
    np2, n2 = 2 * npl, 2 * n
    size = np2 + n2 + m * delay
    big = np.zeros((size, size))
    pz, oz = slice(0, np2), slice(np2, np2 + n2)
    big[pz, pz] = phi_p
    big[oz, pz] = step_y @ cp
    big[oz, oz] = step_z
    if delay:
        us = slice(np2 + n2, np2 + n2 + m)                # u_k = c_{k-d}
        big[pz, us] = gam_p                               # u_k held over the step
        big[oz, us] = gam_o
        for i in range(1, delay):                         # the line moves on by one
            big[np2 + n2 + (i - 1) * m:np2 + n2 + i * m, np2 + n2 + i * m:np2 + n2 + (i + 1) * m] \
                = np.eye(m)
        last = slice(size - m, size)                      # c_k joins the line
        big[last, pz] = cmd_p                             # (d = 1: u_{k+1} = c_k)
        big[last, oz] = cmd_z
    else:
        big[pz, pz] += gam_p @ cmd_p
        big[pz, oz] += gam_p @ cmd_z
        big[oz, pz] += gam_o @ cmd_p
        big[oz, oz] += gam_o @ cmd_z
    return big


def _delay(delay):
    """Return `delay` as an int ``>= 0`` (samples), else raise."""
    if isinstance(delay, (bool, np.bool_)) or not isinstance(delay, (int, np.integer)) \
            or delay < 0:
        raise ControlDesignError(f'delay = {delay!r}: expected an integer >= 0 (samples)')
    return int(delay)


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
                      damping_ratio=0.0, tolerance=RATE_TOLERANCE,
                      model_damping_ratio=0.0) -> ClosedLoopReport:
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
    delay : int
        Samples ``d >= 0`` between the estimate and the plant applying its
        command (1: the ROS loop; 0: the ideal loop; ``d``: ``u_k =
        c_{k-d}``; module notes).
    damping_ratio : float
        The plant's modal damping ``zeta`` (``0 <= zeta < 1``).
    tolerance : float
        Rate change (1/s) below which a mode is ``unchanged``
        (`RATE_TOLERANCE`).
    model_damping_ratio : float
        The observer model's modal damping (``beam.damping_ratio``: the
        observer nodes propagate with it, every method), ``0 <= zeta < 1``.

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
                             damping_ratio, model_damping_ratio)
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
