"""
Run-time changes of the observer settings: checked in full, then applied in one call.

`prepare_settings` is what the observer node's parameter callback runs: it
checks every changed setting and builds what the change needs (a new model
observer for a `REBUILD` key, the matrices of new gains), changing nothing,
and returns the call that swaps it all in (which cannot fail).  A refusal
(`ParameterError`, `SwitchRefused`) leaves the estimator as it was.
"""

from typing import Callable

from beam_observer.core.estimator import make_observer, settings_timing

# Changing these settings builds a new model observer (the state carries over,
# nothing else; refused while the running one has not run its dwell:
# `beam_observer.core.estimator.StreamingEstimator.switch`).
REBUILD = ('observer.method', 'observer.kalman.measurement_sigma', 'observer.kalman.process_sigma')


def _nothing():
    pass


def prepare_settings(est, system, new, old) -> Callable[[], None]:
    """
    Check the change from settings `old` to `new`; return the call that applies it.

    Parameters
    ----------
    est : beam_observer.core.estimator.StreamingEstimator
        The running estimator.
    system : ModalSystem
        The model a new observer is built for.
    new, old : beam_observer.config.settings.Settings
        The settings asked for and those in force.

    Returns
    -------
    callable
        Applies, in order: the new observer (`StreamingEstimator.switch`,
        the state carried over) or the new gains, then the timing and
        publishing rules (`StreamingEstimator.configure`).

    Raises
    ------
    ParameterError
        A timing rule, gains or noise model out of range (under the core's
        argument names: the caller translates them to parameter keys).
    SwitchRefused
        A new observer before the running one has run its dwell.

    """
    timing = settings_timing(new)
    est.check_configuration(**timing)           # raises before anything changed
    changed = [k for k in REBUILD if new.values.get(k) != old.values.get(k)]
    if changed:
        name, value = changed[0], new.values.get(changed[0])
        observer = make_observer(system, new)
        est.check_switch(observer, name, value)

        def observer_change():
            est.switch(observer, name, value)
    elif list(new.gains) != list(old.gains):
        observer_change = est.observer.prepare_gains(new.gains)
    else:
        observer_change = _nothing

    def apply():
        observer_change()
        est.configure(**timing)
    return apply
