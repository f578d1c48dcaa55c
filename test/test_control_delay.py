"""
The closed-loop check at a command delay of d samples (controller.max_delay).

Against the classes stepped in time and a hand computation of a one-mode loop.
"""

from beam_observer.config.settings import Settings
from beam_observer.core.control import (
    closed_loop_check, closed_loop_matrix, ControlDesignError, design_lqr, discretise)
from beam_observer.core.modal import ModalSystem
from beam_observer.core.observer import injection_matrix, Observer
from beam_observer.core.plant import ModalPlant
from beam_observer.core.projection import paper_start
from beam_observer.studies.control_study import simulate_closed_loop
import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment

ST = Settings()
DT = 1e-3
INPUT_WEIGHTS = [1 / 44.5 ** 2, 1e4 / 0.34 ** 2, 1e4 / 0.34 ** 2]


def _gain(n, weight=1e3):
    w = np.full(n, 1e-3)
    w[:4] = weight
    return design_lqr(ST.system(n), DT, w, INPUT_WEIGHTS)


def _match(lam, ref):
    rows, cols = linear_sum_assignment(np.abs(lam[:, None] - ref[None, :]))
    return np.max(np.abs(lam[rows] - ref[cols]))


@pytest.mark.parametrize('delay', [0, 1])
def test_delays_0_and_1_build_the_same_map_as_before(delay):
    """The state (z, zbar[, u]) and the map of delay 0 and 1 are unchanged by the delay line."""
    obs, pl = ST.system(4), ST.system(6)
    k = _gain(4)
    big = closed_loop_matrix(obs, pl, ST.gains, k, DT, delay=delay)
    assert big.shape == (2 * 6 + 2 * 4 + 3 * delay,) * 2
    if delay:
        # the last block row is c_k; the applied input feeds plant and observer
        zero_line = closed_loop_matrix(obs, pl, ST.gains, np.zeros_like(k), DT, delay=1)
        np.testing.assert_array_equal(big[:20, :], zero_line[:20, :])


@pytest.mark.parametrize('delay', [2, 3])
def test_the_delay_line_shifts_the_held_commands(delay):
    """State (z, zbar, c_{k-d}, .., c_{k-1}): slot i + 1 moves to slot i, c_k joins last."""
    obs, pl = ST.system(4), ST.system(5)
    k = _gain(4)
    m = 3
    big = closed_loop_matrix(obs, pl, ST.gains, k, DT, delay=delay)
    one = closed_loop_matrix(obs, pl, ST.gains, k, DT, delay=1)
    base = 2 * 5 + 2 * 4
    assert big.shape == (base + m * delay,) * 2
    # plant and observer see only the applied slot, as with delay 1
    np.testing.assert_array_equal(big[:base, :base + m], one[:base, :])
    assert not np.any(big[:base, base + m:])
    # the line: identity blocks above the diagonal, the new command in the last slot
    for i in range(delay - 1):
        np.testing.assert_array_equal(
            big[base + i * m:base + (i + 1) * m, base + (i + 1) * m:base + (i + 2) * m],
            np.eye(m))
    np.testing.assert_array_equal(big[-m:, :base], one[-m:, :base])
    assert not np.any(big[-m:, base:])


def _stiff(n):
    """Return the lone controller of test/ros/test_controller_node.py: stable at d = 1, 2."""
    return design_lqr(ST.system(n), DT, [1e3], [1.0, 100.0, 100.0])


@pytest.mark.parametrize('gain, npl, delay, steps, window', [
    (_stiff, 6, 2, 20000, 5000),        # matched, decays at -1.14 1/s
    (_stiff, 6, 3, 1500, 500),          # matched, grows at +12 1/s
    (_gain, 7, 2, 400, 100),            # one residual mode: spillover, +340 1/s
    (_gain, 7, 3, 400, 100),
])
def test_simulation_at_a_longer_delay_follows_the_checked_rate(gain, npl, delay, steps,
                                                               window):
    """Plant, observer and controller stepped as classes, u_k = c_{k-d}: rate = abscissa."""
    obs, pl = ST.system(6), ST.system(npl)
    k = gain(6)
    report = closed_loop_check(obs, pl, ST.gains, k, DT, delay=delay)
    assert report.delay == delay
    plant = ModalPlant(pl, DT, paper_start(pl.omega))
    t, energy, _, _, _ = simulate_closed_loop(plant, Observer(obs, ST.gains, DT), k, steps,
                                              delay=delay)
    rate = np.log(energy[-1] / energy[-1 - window]) / (t[-1] - t[-1 - window]) / 2
    assert rate == pytest.approx(report.spectral_abscissa, rel=0.05), (rate, report.one_line())


def test_a_longer_delay_destabilises_what_a_short_one_damps():
    """The stiff design on the matched 6-mode beam: stable at d = 1, 2, growing at d = 3."""
    obs = ST.system(6)
    rates = [closed_loop_check(obs, obs, ST.gains, _stiff(6), DT, delay=d).spectral_abscissa
             for d in (1, 2, 3)]
    assert rates[0] < rates[1] < 0 < rates[2], rates


@pytest.mark.parametrize('delay', [2, 3])
def test_one_mode_matches_the_hand_characteristic_polynomial(delay):
    """
    One mode, one input, one output, a matched observer: the roots by hand.

    With the matched observer the estimate error ``e = z - zbar`` obeys ``e_{k+1}
    = Phi (I - Kc C) e_k`` whatever the input, and ``c_k = -k z_k + k (I - Kc C)
    e_k``, so the loop separates: the error map's two eigenvalues, and those of
    ``z_{k+1} = Phi z_k - g k z_{k-d}`` with its delay line of ``d`` scalars,
    the ``d + 2`` roots of

        p(lambda) = lambda^d det(lambda - Phi) + k adj(lambda - Phi) g

    where ``Phi = [[c, s], [-s, c]]`` (``c, s = cos, sin(omega h)``):
    ``det = lambda^2 - 2 c lambda + 1``, ``k adj g = (k.g) lambda - c (k.g)
    + s (k_1 g_2 - k_2 g_1)``.
    """
    omega, b, c1 = 20.0, 0.7, 1.3
    system = ModalSystem(np.array([omega]), np.array([[b]]), np.array([[c1]]))
    dt = 2e-3
    phi, gam = discretise(system, dt)
    g = gam[:, 0]
    kvec = np.array([3.0, 5.0])
    cs, sn = np.cos(omega * dt), np.sin(omega * dt)
    assert np.allclose(phi, [[cs, sn], [-sn, cs]])
    kg = kvec @ g
    poly = np.zeros(delay + 3)
    poly[:3] = [1.0, -2 * cs, 1.0]                  # lambda^d (lambda^2 - 2 c lambda + 1)
    poly[-2] += kg                                  # + (k.g) lambda
    poly[-1] += -cs * kg + sn * (kvec[0] * g[1] - kvec[1] * g[0])
    gains = np.array([5.0])
    kin = np.vstack([injection_matrix(system.c1, gains, dt), np.zeros((1, 1))])
    error = np.linalg.eigvals(phi @ (np.eye(2) - kin @ system.c_matrix()))
    ref = np.concatenate([np.roots(poly), error])
    lam = np.linalg.eigvals(closed_loop_matrix(system, system, gains, kvec[None, :], dt,
                                               delay=delay))
    assert lam.size == ref.size == delay + 4
    assert _match(lam, ref) < 1e-9


@pytest.mark.parametrize('bad', [-1, 1.5, '2', True, None])
def test_a_delay_that_is_not_an_integer_at_least_0_is_refused(bad):
    s = ST.system(2)
    with pytest.raises(ControlDesignError, match='delay'):
        closed_loop_check(s, s, ST.gains, np.zeros((3, 4)), DT, delay=bad)
