"""
Recordings in memory (tests, the noise study).

The issue's true beam, a plant run recorded as a `Record`, the
identification chirp.
"""

from dataclasses import replace

from beam_observer.studies.identify.data import Record
from beam_observer.studies.identify.model import _values, base_beam
import numpy as np


TRUTH_OFFSETS = {'beam.bending_stiffness': 1.03, 'beam.linear_density': 0.98,
                 'beam.body_mass': 0.92, 'beam.spring_stiffness': 1.06}
TRUTH_DAMPING = 0.002


def true_beam(values, offsets=None):
    """Return the beam of `values` with the issue's offsets (EI +3, rho -2, m -8, kappa +6 %)."""
    offsets = TRUTH_OFFSETS if offsets is None else offsets
    beam = base_beam(_values(values))
    return replace(beam, **{k[len('beam.'):]: getattr(beam, k[len('beam.'):]) * f
                            for k, f in offsets.items()})


def true_values(values):
    """Return the true beam's parameters (`true_beam`, `TRUTH_DAMPING`) by parameter name."""
    beam = true_beam(values)
    return {'beam.bending_stiffness': beam.bending_stiffness,
            'beam.linear_density': beam.linear_density, 'beam.body_mass': beam.body_mass,
            'beam.spring_stiffness': beam.spring_stiffness,
            'beam.damping_ratio': TRUTH_DAMPING}


def record_plant(system, dt, t_end, signals, damping_ratio=0.0, noise_sigma=0.0, seed=0,
                 initial_state=None, source='simulated'):
    """
    Run a `beam_observer.core.plant.ModalPlant` (modal or finite-element system) and record it.

    The same loop as ``plant_node``: output at ``t_k``, then the step with
    ``u(t_k)`` held.  `noise_sigma` (per output, or one value) is
    `MeasurementNoise`.

    Returns
    -------
    Record

    """
    from beam_observer.core.plant import input_vector, MeasurementNoise, ModalPlant
    noise = None
    if np.any(np.asarray(noise_sigma) > 0):
        noise = MeasurementNoise(noise_sigma, system.n_outputs, seed)
    plant = ModalPlant(system, dt, initial_state, noise, damping_ratio)
    n = int(round(t_end / dt)) + 1
    t = np.arange(n) * dt
    u = np.empty((n, system.n_inputs))
    y = np.empty((n, system.n_outputs))
    for k in range(n):
        u[k] = input_vector(signals, system.n_inputs, t[k])
        y[k] = plant.output()
        plant.step(u[k])
    return Record(t, u, y, tuple(system.input_names), tuple(system.output_names), source)


def chirp(amplitude=1.0, f_start=1.0, f_end=120.0, sweep=10.0, channel=0):
    """Return the identification input: a linear chirp on the body force, every `sweep` s."""
    from beam_observer.core.plant import InputSignal
    return [InputSignal('chirp', channel, amplitude, f_start, f_end, sweep)]
