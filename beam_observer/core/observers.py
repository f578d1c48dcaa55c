"""
The observer factory: one registry from method name to the observer that implements it.

`OBSERVERS` maps each ``observer.method`` (``sampled``, ``zoh``: the
Luenberger observer `beam_observer.core.observer.Observer`; ``kalman``: the
steady-state Kalman filter `beam_observer.core.kalman.KalmanObserver`) to a
builder taking plain arguments; `METHODS` lists the names (the parameter
schema reads them from here); `build_observer` makes one.
"""

from typing import Callable, Dict

from beam_observer.core.errors import ParameterError
from beam_observer.core.kalman import KalmanObserver
from beam_observer.core.observer import Observer
from beam_observer.core.observer_base import ObserverInterface


def _luenberger(method):
    def build(system, dt, gains, measurement_sigma, process_sigma, initial_state,
              damping_ratio=0.0):
        return Observer(system, gains, dt, method, initial_state, damping_ratio)
    return build


def _kalman(system, dt, gains, measurement_sigma, process_sigma, initial_state,
            damping_ratio=0.0):
    kf = KalmanObserver(system, dt, measurement_sigma, process_sigma, initial_state,
                        damping_ratio)
    kf.dwell            # computed now, not in a parameter callback that switches away
    return kf


# method -> builder(system, dt, gains, measurement_sigma, process_sigma, initial_state,
#                   damping_ratio)
OBSERVERS: Dict[str, Callable[..., ObserverInterface]] = {
    'sampled': _luenberger('sampled'),
    'zoh': _luenberger('zoh'),
    'kalman': _kalman,
}
METHODS = tuple(OBSERVERS)


def build_observer(system, method: str, dt: float, gains, measurement_sigma=None,
                   process_sigma=None, initial_state=None,
                   damping_ratio: float = 0.0) -> ObserverInterface:
    """
    Build the observer that `method` names (a key of `OBSERVERS`).

    Parameters
    ----------
    system : ModalSystem
        The model.
    method : str
        ``sampled``, ``zoh`` (`Observer`) or ``kalman``
        (`beam_observer.core.kalman.KalmanObserver`).
    dt : float
        Nominal sample step (s).
    gains : sequence of float
        ``gamma_s`` (``sampled``, ``zoh``; validated but unused by ``kalman``).
    measurement_sigma, process_sigma
        The Kalman filter's noise model (``kalman`` only).
    initial_state : ndarray, shape (2N,), optional
        The initial guess; zero by default.
    damping_ratio : float
        ``zeta`` of the model (``beam.damping_ratio``), every method.

    Returns
    -------
    ObserverInterface
        For ``kalman`` its ``dwell`` is computed here (seconds at N = 40),
        not on first use: a switch away from it can then be refused at once.

    Raises
    ------
    ParameterError
        If `method` is not a key of `OBSERVERS`.

    """
    try:
        build = OBSERVERS[method]
    except (KeyError, TypeError):
        raise ParameterError('method', method, ' or '.join(METHODS)) from None
    return build(system, dt, gains, measurement_sigma, process_sigma, initial_state,
                 damping_ratio)
