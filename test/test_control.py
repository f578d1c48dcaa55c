"""The discrete LQR and the closed-loop spillover check (issue 14), against independent results."""

from beam_observer.model.control import (
    closed_loop_check, closed_loop_matrix, ControlDesignError, design_lqr, discretise,
    simulate_closed_loop)
from beam_observer.model.modal import ModalSystem
from beam_observer.model.observer import injection_matrix, Observer
from beam_observer.model.plant import ModalPlant
from beam_observer.model.spillover import paper_start
from beam_observer.settings import Settings
from hypothesis import given, settings, strategies as st
import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment

ST = Settings()
DT = 1e-3
# a gentle design: every input, modes 1-4 weighted (the rest lightly)
INPUT_WEIGHTS = [1 / 44.5 ** 2, 1e4 / 0.34 ** 2, 1e4 / 0.34 ** 2]


def mode_weights(n, first=4, weight=1e3, rest=1e-3):
    w = np.full(n, rest)
    w[:first] = weight
    return w


def riccati_by_iteration(phi, gam, q, r, steps=200000):
    """Return the LQR gain by value iteration of the Riccati difference equation (no scipy)."""
    p = q.copy()
    for _ in range(steps):
        k = np.linalg.solve(r + gam.T @ p @ gam, gam.T @ p @ phi)
        p_new = q + phi.T @ p @ (phi - gam @ k)
        if np.max(np.abs(p_new - p)) <= 1e-13 * np.max(np.abs(p_new)):
            return k
        p = p_new
    raise AssertionError('value iteration did not converge')


def test_lqr_matches_value_iteration_on_a_one_mode_beam():
    """One mode, one input: K from the Riccati recursion iterated to convergence, by hand."""
    w, b = 18.9, 0.79
    sys1 = ModalSystem(np.array([w]), np.array([[b]]), np.array([[b]]))
    dt = 1e-2
    k = design_lqr(sys1, dt, 2.0, 0.5)
    # exact ZOH by hand: xi' = w eta, eta' = -w xi + b u
    c, s = np.cos(w * dt), np.sin(w * dt)
    phi = np.array([[c, s], [-s, c]])
    gam = np.array([[(1 - c) / w * b], [s / w * b]])
    np.testing.assert_allclose(discretise(sys1, dt)[0], phi, rtol=0, atol=1e-15)
    np.testing.assert_allclose(discretise(sys1, dt)[1], gam, rtol=0, atol=1e-15)
    k_ref = riccati_by_iteration(phi, gam, np.eye(2), np.array([[0.5]]))   # Q = diag(2, 2) / 2
    np.testing.assert_allclose(k, k_ref, rtol=1e-8)
    assert np.max(np.abs(np.linalg.eigvals(phi - gam @ k))) < 1


def test_scalar_closed_loop_map_by_hand():
    """N = NP = 1: the augmented one-step map written out entry by entry."""
    w, b, cc, gamma, dt = 30.0, 0.7, 0.9, 4.0, 2e-3
    sys1 = ModalSystem(np.array([w]), np.array([[b]]), np.array([[cc]]))
    kx = np.array([[1.5, -2.5]])
    c, s = np.cos(w * dt), np.sin(w * dt)
    gx, ge = (1 - c) / w * b, s / w * b
    kc = dt * cc * gamma / (1 + dt * gamma * cc * cc)      # the implicit injection, r = 1
    # state (xi, eta, xibar, etabar); zbar_{k|k} = (xibar + kc (cc xi - cc xibar), etabar)
    # u = -k1 xibar_{k|k} - k2 etabar; plant and observer step with u (delay 0)
    k1, k2 = kx[0]
    u_row = np.array([-k1 * kc * cc, 0.0, -k1 * (1 - kc * cc), -k2])
    ref = np.zeros((4, 4))
    ref[0, :2], ref[1, :2] = [c, s], [-s, c]
    ref[0] += gx * u_row
    ref[1] += ge * u_row
    corr = np.array([kc * cc, 0.0, 1 - kc * cc, 0.0])        # xibar_{k|k}
    ref[2] = c * corr + s * np.array([0, 0, 0, 1]) + gx * u_row
    ref[3] = -s * corr + c * np.array([0, 0, 0, 1]) + ge * u_row
    got = closed_loop_matrix(sys1, sys1, [gamma], kx, dt, delay=0)
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-14)


@pytest.mark.parametrize('n', [4, 6])
def test_matched_closed_loop_obeys_the_separation_principle(n):
    """NP = N, no delay: eig = eig(Phi - Gamma K) union eig of the observer's error map."""
    system = ST.system(n)
    k = design_lqr(system, DT, mode_weights(n), INPUT_WEIGHTS)
    report = closed_loop_check(system, system, ST.gains, k, DT, delay=0)
    phi, gam = discretise(system, DT)
    kin = np.vstack([injection_matrix(system.c1, ST.gains, DT), np.zeros((n, 5))])
    error_map = phi @ (np.eye(2 * n) - kin @ system.c_matrix())
    ref = np.concatenate([np.linalg.eigvals(phi - gam @ k), np.linalg.eigvals(error_map)])
    got = report.eigenvalues
    # match every reference eigenvalue to the nearest computed one
    miss = max(np.min(np.abs(got - x)) for x in ref)
    assert miss < 1e-10
    expect = np.log(np.max(np.abs(ref))) / DT
    assert report.spectral_abscissa == pytest.approx(expect, abs=1e-8)
    assert report.stable and report.modes_with('destabilised') == []


def test_open_loop_leaves_every_plant_mode_unchanged():
    """K = 0 on a 100-mode lossless plant: rates 0 to rounding, verdict ``unchanged``."""
    obs = ST.system(16)
    report = closed_loop_check(obs, ST.system(100), ST.gains, np.zeros((3, 32)), DT)
    assert [v.verdict for v in report.per_mode] == ['unchanged'] * 100
    assert max(abs(v.closed_loop_rate) for v in report.per_mode) < 1e-9
    assert [v.mode for v in report.per_mode] == list(range(1, 101))


@pytest.mark.parametrize('method', ['sampled', 'zoh'])
@pytest.mark.parametrize('n, npl, steps, window', [(6, 6, 20000, 5000), (6, 7, 300, 100)])
def test_simulation_follows_the_checked_rate(n, npl, steps, window, method):
    """
    Plant, observer and controller stepped as classes: energy rate = 2 x the abscissa.

    (6, 6): matched, decays (``sampled``); (6, 7): one residual mode, spillover
    makes it grow.
    """
    obs, pl = ST.system(n), ST.system(npl)
    k = design_lqr(obs, DT, mode_weights(n), INPUT_WEIGHTS)
    report = closed_loop_check(obs, pl, ST.gains, k, DT, method=method, delay=1)
    plant = ModalPlant(pl, DT, paper_start(pl.omega))
    observer = Observer(obs, ST.gains, DT, method=method)
    t, energy, _, _, _ = simulate_closed_loop(plant, observer, k, steps, delay=1)
    rate = np.log(energy[-1] / energy[-1 - window]) / (t[-1] - t[-1 - window]) / 2
    assert rate == pytest.approx(report.spectral_abscissa, rel=0.05)
    # zoh publishes the estimate before y_k acts (it is injected over the next
    # step): one more sample of lag, and the matched loop grows at 0.034 1/s
    assert report.stable == (npl == n and method == 'sampled')


@pytest.mark.parametrize('npl', [6, 7])
def test_simulation_without_delay_follows_the_checked_rate(npl):
    """``delay=0`` (the command applied at its own sample): map and classes agree too."""
    obs, pl = ST.system(6), ST.system(npl)
    k = design_lqr(obs, DT, mode_weights(6), INPUT_WEIGHTS)
    report = closed_loop_check(obs, pl, ST.gains, k, DT, delay=0)
    plant = ModalPlant(pl, DT, paper_start(pl.omega))
    steps, window = (3000, 1000) if npl == 6 else (300, 100)
    t, energy, _, _, _ = simulate_closed_loop(plant, Observer(obs, ST.gains, DT), k, steps,
                                              delay=0)
    rate = np.log(energy[-1] / energy[-1 - window]) / (t[-1] - t[-1 - window]) / 2
    assert rate == pytest.approx(report.spectral_abscissa, rel=0.05)


@pytest.mark.parametrize('call, text', [
    (lambda s: design_lqr(s, 0.0, 1.0, 1.0), 'dt = 0.0'),
    (lambda s: design_lqr(s, DT, [1.0] * 5, 1.0), 'mode_weights'),
    (lambda s: design_lqr(s, DT, 0.0, 1.0), 'mode_weights'),
    (lambda s: design_lqr(s, DT, -1.0, 1.0), 'mode_weights[0] = -1.0'),
    (lambda s: design_lqr(s, DT, 1.0, [1.0, 0.0, 1.0]), 'input_weights[1] = 0.0'),
    (lambda s: design_lqr(s, DT, 1.0, 'x'), 'input_weights'),
    (lambda s: closed_loop_check(s, s, [6.0] * 5, np.zeros((3, 7)), DT), 'K: expected 3 x 8'),
    (lambda s: closed_loop_check(s, s, [6.0] * 4, np.zeros((3, 8)), DT), 'gains'),
    (lambda s: closed_loop_check(s, s, [6.0] * 5, np.zeros((3, 8)), DT, method='x'), 'method'),
    (lambda s: closed_loop_check(s, s, [6.0] * 5, np.zeros((3, 8)), DT, damping_ratio=1.5),
     'damping_ratio'),
])
def test_bad_arguments_are_refused_in_the_functions_own_names(call, text):
    with pytest.raises(ControlDesignError) as err:
        call(ST.system(4))
    assert text in str(err.value)
    assert '\n' not in str(err.value) and '--' not in str(err.value)
    assert isinstance(err.value, ValueError)


@given(n=st.integers(1, 6), r=st.integers(1, 3), m=st.integers(1, 3),
       seed=st.integers(0, 2 ** 31 - 1), gamma=st.floats(0.1, 50.0),
       dt=st.floats(1e-4, 2e-2), delay=st.sampled_from([0, 1]))
@settings(max_examples=40)
def test_random_matched_loops_split_into_controller_and_observer(n, r, m, seed, gamma, dt,
                                                                 delay):
    """
    Any beam-like modal system: the matched loop's eigenvalues are the separation's.

    With a one-sample delay the controller part is ``[[Phi, Gamma], [-K, 0]]``
    on ``(z, u)``: eig(closed loop) = eig(that, or Phi - Gamma K without the
    delay) union eig(observer error map), matched one to one.
    """
    rng = np.random.default_rng(seed)
    omega = np.sort(rng.uniform(5.0, 300.0, n))
    system = ModalSystem(omega, rng.normal(size=(n, m)), rng.normal(size=(r, n)))
    k = rng.normal(scale=0.5, size=(m, 2 * n))
    gains = np.full(r, gamma)
    got = closed_loop_matrix(system, system, gains, k, dt, delay=delay)
    phi, gam = discretise(system, dt)
    kin = np.vstack([injection_matrix(system.c1, gains, dt), np.zeros((n, r))])
    error_map = phi @ (np.eye(2 * n) - kin @ system.c_matrix())
    if delay:
        feedback = np.block([[phi, gam], [-k, np.zeros((m, m))]])
    else:
        feedback = phi - gam @ k
    ref = np.concatenate([np.linalg.eigvals(feedback), np.linalg.eigvals(error_map)])
    lam = np.linalg.eigvals(got)
    rows, cols = linear_sum_assignment(np.abs(lam[:, None] - ref[None, :]))
    assert np.max(np.abs(lam[rows] - ref[cols])) < 1e-6 * max(1.0, np.max(np.abs(ref)))
