"""
Method switches, gains and timing changed while the estimator runs (issue 9, items 1, 2, 7).

Everything here runs on the core (no ROS): an exact matched plant
(`ModalPlant`, no noise) feeds the `StreamingEstimator` in lockstep, so the
error ``e = z - zbar`` is known exactly.
"""

from beam_observer.core.beam import BeamParameters
from beam_observer.core.errors import ParameterError
from beam_observer.core.estimator import StreamingEstimator, SwitchRefused
from beam_observer.core.kalman import KalmanObserver
from beam_observer.core.modal import build_system
from beam_observer.core.observer import injection_matrix, Observer
from beam_observer.core.plant import input_vector, InputSignal, ModalPlant
from beam_observer.core.status import ERROR, fault_status, OK
from beam_observer.core.zoh import zoh_matrices
from beam_observer.studies.analysis import paper_initial_error
from hypothesis import example, given, HealthCheck, settings, strategies as st
import numpy as np
import pytest

H = 1e-3
DT_NS = 1_000_000
SINE = [InputSignal('sine', 0, 1.0, 3.0)]


@pytest.fixture(scope='module')
def sys16():
    return build_system(BeamParameters(), 16)


class Rig:
    """An exact plant feeding an estimator sample by sample (1 kHz, stamps k * 1 ms)."""

    def __init__(self, system, observer, **kwargs):
        self.system = system
        self.plant = ModalPlant(system, H, paper_initial_error(system))
        self.est = StreamingEstimator(observer, **kwargs)
        self.k = 0
        self.history = {}           # stamp -> true state, the last 200 samples
        self.e0 = self.error()

    def _u(self):
        return input_vector(SINE, self.system.n_inputs, self.plant.time)

    def error(self):
        """``||e||^2`` at the estimate time (the initial error before any sample)."""
        est = self.est
        truth = self.plant.state if est.time_ns is None else self.history[est.time_ns]
        return float(np.sum((truth - est.observer.state) ** 2))

    def step(self, n=1, outputs=True):
        """Run `n` samples (with outputs or, for a gap, inputs only)."""
        for _ in range(n):
            t = self.k * DT_NS
            self.history[t] = self.plant.state
            self.history.pop(t - 200 * DT_NS, None)
            u = self._u()
            self.est.add_input(t, u, t)
            if outputs:
                self.est.add_output(t, self.plant.output(), t)
            self.est.advance(t)
            self.plant.step(u)
            self.k += 1
        return self.error()


def _error_map_sampled(system, gamma, h):
    """``e <- exp(A h) (I + h C^T Gamma C)^{-1} e`` as a 2N x 2N matrix, (xi, eta) order."""
    n = system.n_modes
    k = injection_matrix(system.c1, np.asarray(gamma, dtype=float), h)
    inj = np.eye(2 * n)
    inj[:n, :n] -= k @ system.c1
    theta = system.omega * h
    rot = np.block([[np.diag(np.cos(theta)), np.diag(np.sin(theta))],
                    [-np.diag(np.sin(theta)), np.diag(np.cos(theta))]])
    return rot @ inj


@settings(max_examples=25, deadline=None)
@given(gamma=st.lists(st.floats(1e-3, 1e4), min_size=5, max_size=5),
       h=st.sampled_from([1e-4, 1e-3, 7e-3, 2e-2]))
def test_sampled_and_zoh_error_maps_are_non_expansive(gamma, h):
    """The claim the switching policy rests on, checked numerically: ||M||_2 <= 1."""
    system = build_system(BeamParameters(), 6)
    m_sampled = _error_map_sampled(system, gamma, h)
    assert np.linalg.norm(m_sampled, 2) <= 1 + 1e-12
    phi, _, _ = zoh_matrices(system, np.asarray(gamma), h)
    assert np.linalg.norm(phi, 2) <= 1 + 1e-9


def test_kalman_error_map_expands_and_its_dwell_contracts(sys16):
    """One Kalman step has 2-norm 19 at N = 16; from its dwell n on, ||M^m|| <= 1/2."""
    kf = KalmanObserver(sys16, H, [1e-3], 0.1)
    m = kf.error_map
    assert np.linalg.norm(m, 2) > 10             # 19.0: a switch right after one step expands
    n = kf.dwell
    assert 100 < n < 5000, n
    p = np.linalg.matrix_power(m, n)
    norms = []
    for _ in range(n, 2 * n):
        norms.append(np.linalg.norm(p, 2))
        p = m @ p
    assert max(norms) <= 0.5                      # every m in [n, 2n): so every m >= n
    assert np.linalg.norm(np.linalg.matrix_power(m, n // 4), 2) > 0.5


def test_zoh_then_sampled_forgets_the_held_output(sys16):
    """Switch zoh -> sampled: the last zoh sample is not injected again (it was: 2e-3)."""
    rig = Rig(sys16, Observer(sys16, [6.0] * 5, H, 'zoh'))
    rig.step(300)
    rig.est.switch(Observer(sys16, [6.0] * 5, H, 'sampled'))
    e = rig.step(20000)
    assert e < 1e-20 * rig.e0, e


def test_switch_away_from_kalman_waits_for_its_dwell(sys16):
    kf = KalmanObserver(sys16, H, [1e-3], 0.1)
    rig = Rig(sys16, kf)
    rig.step(10)
    state = rig.est.observer.state
    with pytest.raises(SwitchRefused) as err:
        rig.est.switch(Observer(sys16, [6.0] * 5, H, 'zoh'))
    assert f'try again in {kf.dwell - 10} samples' in str(err.value)
    assert rig.est.observer is kf
    np.testing.assert_array_equal(rig.est.observer.state, state)
    rig.step(kf.dwell - 10)
    state = rig.est.observer.state
    rig.est.switch(Observer(sys16, [6.0] * 5, H, 'zoh'))
    assert rig.est.observer.method == 'zoh'
    np.testing.assert_array_equal(rig.est.observer.state, state)     # the state, copied
    # sampled and zoh need no dwell
    rig.est.switch(Observer(sys16, [6.0] * 5, H, 'sampled'))
    rig.est.switch(KalmanObserver(sys16, H, [1e-3], 0.1))


_PEAKS = {}


def _peak(kf):
    """Return max over m < 2 dwell of ||M^m||_2: the most a Kalman run can amplify the error."""
    key = (tuple(kf.measurement_sigma), kf.process_sigma)
    if key not in _PEAKS:
        m, p, peak = kf.error_map, np.eye(kf.error_map.shape[0]), 1.0
        for _ in range(2 * kf.dwell):
            p = m @ p
            peak = max(peak, np.linalg.norm(p, 2))
        _PEAKS[key] = peak
    return _PEAKS[key]


# The storm: 10 zoh steps, 40 Kalman steps, repeated (spectral radius 2.22 per
# cycle without a dwell: ||e||^2 grew 1.45-fold per cycle, past the bound after 18).
ALTERNATING = [(('method', 'zoh', 1e-3, 0.1), 10), (('method', 'kalman', 1e-3, 0.1), 40)] * 25


CHANGE = st.one_of(
    st.tuples(st.just('method'), st.sampled_from(['sampled', 'zoh', 'kalman']),
              st.floats(1e-4, 1e-2), st.floats(0.01, 1.0)),
    st.tuples(st.just('gains'), st.lists(st.floats(0.5, 50.0), min_size=5, max_size=5)),
    st.tuples(st.just('timing'), st.integers(0, 3)),
    st.tuples(st.just('gap'), st.integers(1, 40)),
)


@settings(max_examples=10, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                 HealthCheck.data_too_large])
@given(changes=st.lists(st.tuples(CHANGE, st.integers(1, 80)), min_size=1, max_size=25))
@example(changes=ALTERNATING)
def test_any_sequence_of_accepted_changes_converges(changes):
    """
    Random method switches, gains, reorder windows and output gaps between runs of samples.

    During the sequence ||e||^2 stays below the Kalman transient bound times
    the initial error; afterwards the sampled observer takes it to round-off.
    Before the fix the held zoh output stayed injected (a floor near 2e-3)
    and alternating methods diverged (to 7e23, then NaN).
    """
    system = _SYS16
    gains = [6.0] * 5
    rig = Rig(system, Observer(system, gains, H, 'sampled'), reorder_window=0.0,
              sensor_timeout=1.0)
    rig.e0 = rig.step(1)     # the error at the first sample (the input moves the plant before)
    bound = 1.0
    for change, n in changes:
        kind = change[0]
        try:
            if kind == 'method':
                _, method, sigma_v, sigma_w = change
                if method == 'kalman':
                    new = KalmanObserver(system, H, [sigma_v], sigma_w)
                    bound = max(bound, _peak(new) ** 2)
                else:
                    new = Observer(system, gains, H, method)
                rig.est.switch(new)
            elif kind == 'gains':
                gains = change[1]
                rig.est.observer.set_gains(gains)     # every method (kalman: unused)
            elif kind == 'timing':
                rig.est.set_timing(change[1] * 1e-3, 0.5, 0.5)
        except SwitchRefused:
            pass                                  # refused: nothing changed, go on
        if kind == 'gap':
            rig.step(change[1], outputs=False)
        e = rig.step(n)
        assert np.isfinite(e) and e <= 1.01 * bound * rig.e0 + 1e-6, (e, bound, rig.e0)
    assert rig.est.nonfinite_resets == 0
    while True:
        try:
            rig.est.switch(Observer(system, [6.0] * 5, H, 'sampled'))
            break
        except SwitchRefused:
            rig.step(50)
    rig.est.set_timing(0.0, 0.5, 0.5)
    for _ in range(40):
        e = rig.step(500)
        if e < 1e-20 * rig.e0:
            break
    assert e < 1e-20 * rig.e0, e


_SYS16 = build_system(BeamParameters(), 16)


def test_zoh_gap_propagates_open_loop(sys16):
    """
    A 100 ms output gap with zoh: ||e||^2 stays where open-loop propagation keeps it.

    The exact flow is orthogonal and the plant matched, so open loop keeps
    ||e|| constant; the held sample used to be injected over the whole gap
    (issue: 1.9e-6 floor -> 3.0e-3 after 100 ms).
    """
    rig = Rig(sys16, Observer(sys16, [6.0] * 5, H, 'zoh'), sensor_timeout=1.0)
    rig.step(3000)
    before = rig.error()
    rig.step(100, outputs=False)
    after = rig.step(1)      # the gap is propagated when the next sample comes
    assert rig.est.processed == 3001 and rig.est.time_ns == 3100 * DT_NS
    assert after <= before * (1 + 1e-6), (before, after)


@pytest.mark.parametrize('gains', [[1e305] * 5, [6.0, 6.0, 1e200, 6.0, 6.0], [1e308] * 5])
def test_gains_whose_injection_is_unusable_are_refused(sys16, gains):
    """Finite positive gains that overflow or make the injection solve meaningless."""
    with pytest.raises(ParameterError) as err:
        Observer(sys16, gains, H)
    assert err.value.name == 'gains'                 # the model's argument, not the key
    assert 'conditioned' in str(err.value) or 'finite' in str(err.value)
    obs = Observer(sys16, [6.0] * 5, H, 'zoh')
    with pytest.raises(ParameterError):
        obs.set_gains(gains)
    assert list(obs.gamma) == [6.0] * 5


def test_a_non_finite_state_is_reset_counted_and_reported(sys16):
    rig = Rig(sys16, Observer(sys16, [6.0] * 5, H))
    rig.step(50)
    assert fault_status(rig.est.nonfinite_resets, None)[0] == OK
    rig.est.observer.xi[3] = np.nan               # however it got there
    rig.step(1)
    assert rig.est.nonfinite_resets == 1
    assert np.all(np.isfinite(rig.est.observer.state))
    assert fault_status(rig.est.nonfinite_resets, 0.5)[0] == ERROR
    e = rig.step(20000)
    assert e < 1e-20 * rig.e0
