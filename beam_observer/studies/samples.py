"""The modal plant's samples at a fixed step, for tests, benchmarks and synthetic bags."""

from beam_observer.core.paper import paper_initial_error
from beam_observer.core.plant import input_vector, ModalPlant
from beam_observer.core.units import NS


def plant_samples(settings, seconds, dt=1e-3, t0_ns=1_000 * NS):
    """
    Yield ``(stamp_ns, u, y, xi, eta)`` of the modal plant (``modes`` modes) every `dt`.

    The plant starts at the paper's ``1/(j omega_j)`` and is driven by
    ``plant.input.*`` of `settings` (a `beam_observer.config.settings.Settings`).
    """
    system = settings.system()
    plant = ModalPlant(system, dt, paper_initial_error(system))
    signals = [settings.input_signal()]
    for k in range(int(round(seconds / dt))):
        u = input_vector(signals, system.n_inputs, plant.time)
        yield t0_ns + k * int(round(dt * NS)), u, plant.output(), plant.xi.copy(), \
            plant.eta.copy()
        plant.step(u)
