"""Plant structural damping ``plant.damping_ratio`` (issue 14): known limits, zeta = 0 kept."""

from beam_observer.config.settings import Settings
from beam_observer.core.control import closed_loop_check, damped_discretise, discretise
from beam_observer.core.plant import ModalPlant
from beam_observer.core.projection import build_plant, paper_start
import numpy as np
import pytest
import scipy.linalg

ST = Settings()


def test_zero_damping_is_todays_plant_bit_for_bit():
    system = ST.system(20)
    z0 = paper_start(system.omega)
    a, b = ModalPlant(system, 1e-3, z0), ModalPlant(system, 1e-3, z0, damping_ratio=0.0)
    u = np.array([1.0, 0.1, -0.2])
    for _ in range(50):
        a.step(u)
        b.step(u)
    assert np.array_equal(a.state, b.state)
    assert type(a.flow).__name__ == 'ModalFlow' and b.damping_ratio == 0.0
    assert build_plant(ST, 1e-3).plant.damping_ratio == 0.0


@pytest.mark.parametrize('zeta', [0.002, 0.05, 0.3])
def test_single_mode_energy_decays_at_twice_zeta_omega(zeta):
    """At whole damped periods the free state is exactly exp(-zeta w t) times the start."""
    system = ST.system(1)
    w = system.omega[0]
    wd = w * np.sqrt(1 - zeta ** 2)
    steps_per_period = 200
    dt = 2 * np.pi / wd / steps_per_period
    plant = ModalPlant(system, dt, np.array([0.3, -0.1]), damping_ratio=zeta)
    e0 = plant.energy()
    for periods in (1, 2, 5):
        while plant.steps < periods * steps_per_period:
            plant.step()
        expect = e0 * np.exp(-2 * zeta * w * plant.time)
        assert plant.energy() == pytest.approx(expect, rel=1e-9)


def test_damped_step_is_the_matrix_exponential():
    """Check the closed form of DampedFlow against expm of the generator and the Van Loan block."""
    system = ST.system(5)
    zeta, dt = 0.02, 1e-3
    phi, gam = damped_discretise(system, dt, zeta)
    n = system.n_modes
    big = np.zeros((2 * n + 3, 2 * n + 3))
    a = np.zeros((2 * n, 2 * n))
    idx = np.arange(n)
    a[idx, n + idx] = system.omega
    a[n + idx, idx] = -system.omega
    a[n + idx, n + idx] = -2 * zeta * system.omega
    big[:2 * n, :2 * n] = a
    big[:2 * n, 2 * n:] = system.b_matrix()
    e = scipy.linalg.expm(big * dt)
    np.testing.assert_allclose(phi, e[:2 * n, :2 * n], rtol=0, atol=1e-13)
    np.testing.assert_allclose(gam, e[:2 * n, 2 * n:], rtol=0, atol=1e-13)
    np.testing.assert_array_equal(damped_discretise(system, dt, 0.0)[0], discretise(system, dt)[0])


def test_open_loop_check_gives_minus_zeta_omega():
    obs = ST.system(6)
    zeta = 0.01
    report = closed_loop_check(obs, ST.system(30), ST.gains, np.zeros((3, 12)), 1e-3,
                               damping_ratio=zeta)
    rates = np.array([v.closed_loop_rate for v in report.per_mode])
    np.testing.assert_allclose(rates, -zeta * ST.system(30).omega, rtol=1e-9)
    assert report.modes_with('unchanged') == list(range(1, 31))


def test_bad_damping_ratio_is_refused_by_name():
    from beam_observer.core.errors import ParameterError
    for bad in (-0.1, 1.0, float('nan'), 'x'):
        with pytest.raises(ParameterError, match='plant.damping_ratio'):
            ModalPlant(ST.system(2), 1e-3, damping_ratio=bad)


def test_build_plant_reads_plant_damping_ratio():
    """``settings['plant.damping_ratio']`` reaches the plant, and a restart keeps it."""
    st = Settings({'plant.modes': 20, 'modes': 6})
    st.values['plant.damping_ratio'] = 0.01      # the schema entry is the settings layer's
    setup = build_plant(st, 1e-3)
    assert setup.plant.damping_ratio == 0.01
    e0 = setup.plant.energy()
    for _ in range(1000):
        setup.plant.step()
    assert setup.plant.energy() < 0.99 * e0
    setup.restart()
    assert setup.plant.damping_ratio == 0.01 and setup.plant.energy() == pytest.approx(e0)


def _cost(phi, gam, k, q, r, z0):
    """Return the closed loop's cost from `z0`, by a Lyapunov solve (not Riccati)."""
    a = phi - gam @ k
    x = scipy.linalg.solve_discrete_lyapunov(a.T, q + k.T @ r @ k)
    return float(z0 @ x @ z0)


def test_the_design_on_the_models_damping_is_optimal_for_that_model():
    """
    ``design_lqr(..., damping_ratio)`` (issue 21.2: the controller designs on the model).

    On the damped model (zeta 0.05, N = 4) the cost of ``u = -K z`` summed by a
    Lyapunov equation, an independent solver: the damped design's K costs less than
    the lossless design's and than any small perturbation of it (first-order
    optimality), and ``zeta = 0`` gives the lossless design exactly.
    """
    from beam_observer.core.control import design_lqr
    system = ST.system(4)
    dt, w, r = 1e-3, [10.0] * 4, [5.05e-4, 86500.0, 86500.0]
    r = r[:system.n_inputs] + [r[-1]] * (system.n_inputs - len(r))
    lossless = design_lqr(system, dt, w, r)
    assert np.array_equal(design_lqr(system, dt, w, r, damping_ratio=0.0), lossless)
    damped = design_lqr(system, dt, w, r, damping_ratio=0.05)
    phi, gam = damped_discretise(system, dt, 0.05)
    q, rm = np.diag(np.concatenate([w, w]) / 2.0), np.diag(r)
    rng = np.random.default_rng(3)
    for j in range(4):
        z0 = np.zeros(8)
        z0[j] = 1.0 / system.omega[j]
        best = _cost(phi, gam, damped, q, rm, z0)
        assert best < (1 - 1e-3) * _cost(phi, gam, lossless, q, rm, z0)   # 0.27-37 %
        for _ in range(5):
            step = rng.standard_normal(damped.shape) * 1e-3 * np.abs(damped).max()
            assert best <= min(_cost(phi, gam, damped + step, q, rm, z0),
                               _cost(phi, gam, damped - step, q, rm, z0))
