"""
Requests from outside the estimator (issue 23.8, 23.10): reset to the initial guess, set the state.

`StreamingEstimator.request_reset` and `StreamingEstimator.set_state` are
what the observer node's ``~/reset`` service and ``~/set_state`` topic call;
here they are driven with injected time, without middleware, against the
matched modal plant (whose true state is known exactly).
"""

from beam_observer.config.settings import Settings
from beam_observer.core.beam import BeamParameters
from beam_observer.core.estimator import NS, SampleRejected, StreamingEstimator
from beam_observer.core.modal import build_system
from beam_observer.core.observers import build_observer
from beam_observer.studies.samples import plant_samples
import numpy as np
import pytest

DT_NS = 1_000_000
SYSTEM = build_system(BeamParameters(), 8)
SAMPLES = list(plant_samples(
    Settings({'modes': 8, 'plant.input.kind': 'sine', 'plant.input.amplitude': 1.0,
              'plant.input.frequency': 3.0}), 400 * DT_NS / NS, DT_NS / NS, t0_ns=0))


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


def _estimator(method):
    obs = build_observer(SYSTEM, method, DT_NS / NS, [6.0] * 5, [1e-3], 0.1)
    return StreamingEstimator(obs)


@pytest.mark.parametrize('method', ['sampled', 'kalman'])
def test_reset_returns_to_the_initial_guess_and_keeps_the_time_line(method):
    est = _estimator(method)
    first = _run(est, SAMPLES[:1])[0]
    before = _run(est, SAMPLES[1:200])[-1]
    assert before < 0.5 * first                     # converging
    t = est.time_ns
    text = est.request_reset()
    assert 'initial guess' in text and est.requested_resets == 1
    assert est.time_ns == t and est.reset_count == 0      # not a time-jump reset
    xi, eta = est.observer.estimate()
    assert not np.any(xi) and not np.any(eta)             # the initial guess (zero)
    # the next sample starts from the initial guess: its error is the initial one
    # of the true state then (the paper's start is the first sample's), not `before`
    stamp, u, y, xi_t, eta_t = SAMPLES[200]
    again = _run(est, SAMPLES[200:])
    # independently: a fresh observer at zero at sample 199's stamp, stepped by hand
    ref = build_observer(SYSTEM, method, DT_NS / NS, [6.0] * 5, [1e-3], 0.1)
    ref.propagate(DT_NS / NS, SAMPLES[199][1])
    fresh = []
    for _, u_k, y_k, xi_k, eta_k in SAMPLES[200:]:
        ref.correct(y_k)
        e = np.concatenate([xi_k, eta_k]) - ref.state
        fresh.append(float(e @ e))
        ref.propagate(DT_NS / NS, u_k)
    np.testing.assert_allclose(again, fresh, rtol=1e-9, atol=1e-30)
    truth = np.concatenate([xi_t, eta_t])
    assert again[0] > 2 * before and again[0] <= truth @ truth      # back near the start


def test_set_state_to_the_truth_gives_zero_error_and_bad_states_are_refused():
    est = _estimator('sampled')
    _run(est, SAMPLES[:50])
    stamp, u, y, xi, eta = SAMPLES[49]
    # the estimate at time_ns is that of sample 49 (corrected): set it to the truth there
    with pytest.raises(SampleRejected) as err:
        est.set_state(xi[:-1], eta)
    assert err.value.reason == 'wrong_length'
    bad = xi.copy()
    bad[2] = np.nan
    with pytest.raises(SampleRejected) as err:
        est.set_state(xi, bad)
    assert err.value.reason == 'non_finite'
    with pytest.raises(SampleRejected) as err:
        est.set_state(['a'] * 8, eta)
    assert err.value.reason == 'not_numbers'
    assert est.states_set == 0
    held = est.observer.state.copy()
    assert np.abs(held - np.concatenate([xi, eta])).max() > 1e-6      # unchanged by refusals
    text = est.set_state(xi, eta)
    assert est.states_set == 1 and 'set on request' in text
    # exact model, exact state: every later estimate is the truth to round-off
    errors = _run(est, SAMPLES[50:150])
    assert max(errors) < 1e-20, max(errors)


def test_flowing_again_only_after_a_logged_stale_spell():
    """Stale before the first sample (never logged): the first sample is not 'flowing again'."""
    est = _estimator('sampled')
    est.configure(sensor_timeout=0.01)
    stale, event = est.update_stale(50 * DT_NS, 0.05)     # no sample yet: stale, silent
    assert stale and event is None
    stamp, u, y, _, _ = SAMPLES[60]
    est.add_input(stamp, u, stamp)
    est.add_output(stamp, y, stamp, stamp / NS)
    tick = est.tick(stamp, stamp / NS)
    assert tick.estimate is not None
    assert all(kind != 'flowing' for kind, _ in tick.events), tick.events
    assert est.stale_since is None
    # a real stale spell, logged, then outputs again: 'flowing' once
    now = stamp + 30 * DT_NS
    tick = est.tick(now, now / NS)
    assert any(kind == 'stale' for kind, _ in tick.events)
    stamp, u, y, _, _ = SAMPLES[91]
    est.add_input(stamp, u, now)
    est.add_output(stamp, y, now, now / NS)
    tick = est.tick(now, now / NS)
    assert ('flowing', 'outputs flowing again') in tick.events
