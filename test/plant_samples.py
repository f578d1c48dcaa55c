"""The modal plant's samples for tests that need no ROS (and the bag helpers in ``test/ros``)."""

from beam_observer.core.plant import input_vector, ModalPlant
from beam_observer.studies.analysis import paper_initial_error

NS = 1_000_000_000


def plant_samples(settings, seconds, dt=1e-3, t0_ns=1_000 * NS):
    """Yield ``(stamp_ns, u, y, xi, eta)`` of the modal plant (``modes`` modes) every `dt`."""
    system = settings.system()
    plant = ModalPlant(system, dt, paper_initial_error(system))
    signals = [settings.input_signal()]
    for k in range(int(round(seconds / dt))):
        u = input_vector(signals, system.n_inputs, plant.time)
        yield t0_ns + k * int(round(dt * NS)), u, plant.output(), plant.xi.copy(), \
            plant.eta.copy()
        plant.step(u)
