"""
Exact modal plant (``linsys``-``output``), input signals and measurement noise.

The plant advances by the exact flow of `beam_observer.core.flow` with the
input held over each step (zero-order hold), so a simulation has no
discretisation error for piecewise-constant inputs.  Signals are sampled at
the start of each step.
"""

from dataclasses import dataclass

from beam_observer.core.errors import ParameterError
from beam_observer.core.flow import (  # noqa: F401 (DampedFlow re-exported)
    check_damping_ratio, DampedFlow, ModalFlow)
import numpy as np

# 'command': the generator is off and the plant node's input comes from its
# ``commands`` topic only (the signal itself is zero).
SIGNAL_KINDS = ('zero', 'step', 'sine', 'chirp', 'command')


@dataclass(frozen=True)
class InputSignal:
    """
    A scalar input signal ``u_i(t)`` on one channel.

    Parameters
    ----------
    kind : {'zero', 'step', 'sine', 'chirp', 'command'}
        ``command`` is zero here (the plant node's commands drive).
    channel : int
        Input index ``i`` (0 = body force in N, ``p >= 1`` = piezo ``p`` in N m).
    amplitude : float
        Units of the channel.
    frequency : float
        Hz (``sine``), start frequency (``chirp``).
    frequency_end : float
        Hz, end frequency of a linear ``chirp``.
    duration : float
        s, sweep time of the ``chirp`` (it repeats).
    start_time : float
        s; the signal is zero before it (``step`` switches on at it).
    phase : float
        rad (``sine``).

    """

    kind: str = 'zero'
    channel: int = 0
    amplitude: float = 0.0
    frequency: float = 1.0
    frequency_end: float = 50.0
    duration: float = 10.0
    start_time: float = 0.0
    phase: float = 0.0

    def __post_init__(self):
        if self.kind not in SIGNAL_KINDS:
            raise ParameterError('kind', self.kind, ' | '.join(SIGNAL_KINDS))
        for name in ('amplitude', 'frequency', 'frequency_end', 'duration',
                     'start_time', 'phase'):
            if not np.isfinite(getattr(self, name)):
                raise ParameterError(name, getattr(self, name), 'a finite number')
        if self.kind == 'chirp' and self.duration <= 0:
            raise ParameterError('duration', self.duration, 'a number > 0 s')

    def __call__(self, t):
        """Value at time `t` (s)."""
        tau = t - self.start_time
        if self.kind in ('zero', 'command') or tau < 0:
            return 0.0
        if self.kind == 'step':
            return self.amplitude
        if self.kind == 'sine':
            return self.amplitude * np.sin(2 * np.pi * self.frequency * tau + self.phase)
        tau = np.mod(tau, self.duration)
        rate = (self.frequency_end - self.frequency) / self.duration
        return self.amplitude * np.sin(2 * np.pi * (self.frequency * tau + 0.5 * rate * tau ** 2))


def input_vector(signals, n_inputs, t):
    """``u(t)`` of length `n_inputs` from a list of `InputSignal` (summed per channel)."""
    u = np.zeros(n_inputs)
    for s in signals:
        if not 0 <= s.channel < n_inputs:
            raise ParameterError('channel', s.channel, f'0..{n_inputs - 1}')
        u[s.channel] += s(t)
    return u


def clip_to_limits(u, limits, limit_list=None):
    """
    Clip `u` in place to ``-limits .. limits``; return whether anything was clipped.

    The actuators' saturation (``plant.input_limits``), of the plant node and
    `PlantDrive`.  `limit_list` (``limits.tolist()``, optional) makes the
    usual case, nothing to clip, a Python-level test: on 3 values several
    times faster than ``np.clip``.
    """
    if limit_list is None:
        limit_list = limits.tolist()
    if any(abs(x) > lim for x, lim in zip(u.tolist(), limit_list)):
        np.minimum(np.maximum(u, -limits, out=u), limits, out=u)
        return True
    return False


class PlantDrive:
    """
    The plant's input ``u(t)``: the generator (`input_vector`) plus a command, clipped.

    What ``plant_node`` applies (``raw_input`` then the clipping to
    ``plant.input_limits``), for the offline runs (``synthesize``,
    ``simulate --plant-modes``).

    Parameters
    ----------
    signals : sequence of InputSignal
    n_inputs : int
        ``k + 1``.
    limits : array_like, shape (k + 1,), optional
        ``|u_i| <= limits_i`` (body force N, patch moments N m); None: no limits.

    Attributes
    ----------
    saturated : int
        Calls whose input was clipped.

    """

    def __init__(self, signals, n_inputs, limits=None):
        self.signals = list(signals)
        self.n_inputs = int(n_inputs)
        self.limits = None if limits is None else np.asarray(limits, dtype=float)
        self._limit_list = None if limits is None else self.limits.tolist()
        self.saturated = 0

    def __call__(self, t, command=None):
        """Return ``u(t)`` (a new array): the generator at `t` (s) plus `command`, clipped."""
        u = input_vector(self.signals, self.n_inputs, t)
        if command is not None:
            u += command
        if self.limits is not None and clip_to_limits(u, self.limits, self._limit_list):
            self.saturated += 1
        return u


class MeasurementNoise:
    """
    Independent Gaussian noise on each output.

    Parameters
    ----------
    sigma : float or sequence of float
        Standard deviation per output, in the output's units; ``>= 0``.
    n_outputs : int
    seed : int, optional
        For reproducible sequences.

    """

    def __init__(self, sigma, n_outputs, seed=None):
        sigma = np.broadcast_to(np.asarray(sigma, dtype=float), (n_outputs,)).copy()
        if not np.all(np.isfinite(sigma)) or np.any(sigma < 0):
            raise ParameterError('sigma', sigma.tolist(), 'finite values >= 0')
        self.sigma = sigma
        self.rng = np.random.default_rng(seed)

    def sample(self):
        """One noise vector."""
        return self.sigma * self.rng.standard_normal(self.sigma.size)


class ModalPlant:
    """
    The truncated beam, advanced exactly.

    The simulated plant is ``ModalPlant(settings.plant_system(), dt, ...)``:
    ``plant.modes`` modes (default 100, ``>= modes``) of the plant's own beam
    (``plant.beam.*`` overriding ``beam.*``).  With ``plant.modes == modes``
    and no override that system is the observer's own, bit for bit (the
    matched case).  The finite-element plant is this class advancing a
    `beam_observer.core.fem.FemSystem` (the same exact modal flow, on the
    finite-element eigenvectors).

    Parameters
    ----------
    system : ModalSystem or FemSystem
    dt : float
        Step (s).
    initial_state : ndarray, shape (2N,), optional
        ``z(0) = (xi, eta)``; zero by default.
    noise : MeasurementNoise, optional
        Added to `output`.
    damping_ratio : float
        ``zeta`` (``plant.damping_ratio``, ``0 <= zeta < 1``): modal damping
        ``2 zeta omega_j`` on every mode (`DampedFlow`; the finite-element
        plant gets it on its own modes).  0 (the default): the paper's
        lossless beam, advanced by `ModalFlow` exactly as before.

    """

    def __init__(self, system, dt, initial_state=None, noise=None, damping_ratio=0.0):
        if not (np.isfinite(dt) and dt > 0):
            raise ParameterError('dt', dt, 'a finite step > 0 s')
        self.system = system
        self.dt = float(dt)
        self.damping_ratio = check_damping_ratio(damping_ratio)
        if self.damping_ratio == 0:
            self.flow = ModalFlow(system.omega, system.b1, self.dt)
        else:
            self.flow = DampedFlow(system.omega, system.b1, self.dt, self.damping_ratio)
        n = system.n_modes
        z0 = np.zeros(2 * n) if initial_state is None else np.asarray(initial_state, float)
        self.xi, self.eta = z0[:n].copy(), z0[n:].copy()
        self.noise = noise
        self.time = 0.0
        self.steps = 0

    @property
    def state(self):
        """``z = (xi, eta)`` as a new array."""
        return np.concatenate([self.xi, self.eta])

    def output(self):
        """``y = C1 xi`` plus noise, if any."""
        y = self.system.c1 @ self.xi
        if self.noise is not None:
            y = y + self.noise.sample()
        return y

    def step(self, u=None):
        """Advance by ``dt`` with `u` held."""
        self.flow.apply(self.xi, self.eta, u)
        self.steps += 1
        self.time = self.steps * self.dt

    def energy(self):
        """
        ``|z|^2 = sum xi_j^2 + eta_j^2`` (twice the modal energy), conserved when ``u = 0``.

        With ``damping_ratio`` ``zeta > 0`` it decays, mode ``j`` as ``exp(-2 zeta omega_j t)``.
        """
        return float(self.xi @ self.xi + self.eta @ self.eta)
