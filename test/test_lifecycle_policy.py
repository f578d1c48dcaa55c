"""
The managed nodes' policy without middleware (issue 23.7).

`beam_observer.core.lifecycle` (what each state does and says) and
`StreamingEstimator.restart` (an observer activated again uses none of the
samples of before its pause and converges again from the initial guess),
against the matched modal plant whose true state is known exactly.
"""

from beam_observer.config.settings import Settings
from beam_observer.core import lifecycle
from beam_observer.core.beam import BeamParameters
from beam_observer.core.estimator import NS, StreamingEstimator
from beam_observer.core.modal import build_system
from beam_observer.core.observers import build_observer
from beam_observer.core.status import ERROR, OK, WARN
from beam_observer.studies.samples import plant_samples
import numpy as np
import pytest

DT = 1_000_000
SYSTEM = build_system(BeamParameters(), 8)
SAMPLES = list(plant_samples(
    Settings({'modes': 8, 'plant.input.kind': 'sine', 'plant.input.amplitude': 1.0,
              'plant.input.frequency': 3.0}), 400 * DT / NS, DT / NS, t0_ns=0))


def _estimator():
    return StreamingEstimator(build_observer(SYSTEM, 'sampled', DT / NS, [6.0] * 5, [1e-3], 0.1))


def _run(est, samples):
    """Feed `samples` in order, one tick each; return ``|z - zbar|^2`` after each."""
    errors = []
    for stamp, u, y, xi, eta in samples:
        est.add_input(stamp, u, stamp)
        est.add_output(stamp, y, stamp, stamp / NS)
        tick = est.tick(stamp, stamp / NS)
        e = np.concatenate([xi - tick.estimate.xi, eta - tick.estimate.eta])
        errors.append(float(e @ e))
    return errors


def test_only_the_active_state_takes_samples():
    assert [s for s in lifecycle.STATES if lifecycle.takes_samples(s)] == ['active']


def test_status_per_state_and_after_a_failure():
    assert lifecycle.lifecycle_status('active')[0] == OK
    assert lifecycle.lifecycle_status('inactive')[0] == WARN
    level, message = lifecycle.lifecycle_status('unconfigured', 'configure: modes: 0')
    assert level == ERROR and 'configure: modes: 0' in message
    with pytest.raises(ValueError, match='not one of'):
        lifecycle.lifecycle_status('sleeping')


def test_restart_forgets_the_pause_and_converges_again():
    est = _estimator()
    first = _run(est, SAMPLES[:1])[0]
    converged = _run(est, SAMPLES[1:150])[-1]
    assert converged < 0.5 * first
    # samples queued just before the pause (not yet folded in) must not be used
    stamp, u, y, _, _ = SAMPLES[150]
    est.add_output(stamp, y + 1e3, stamp + DT, stamp / NS)
    text = est.restart()
    assert 'restarted' in text and est.restarts == 1 and est.reset_count == 0
    assert est.pending == 0
    assert est.time_ns is None and est.last_now_ns is None
    xi, eta = est.observer.estimate()
    assert not np.any(xi) and not np.any(eta)
    # after the pause (samples 151..249 never seen) the error starts at the true
    # state's own size and converges again as from a start
    again = _run(est, SAMPLES[250:])
    _, _, _, xi_t, eta_t = SAMPLES[250]
    assert again[0] > 0.5 * float(xi_t @ xi_t + eta_t @ eta_t) > 0
    assert again[-1] < 0.5 * again[0]
