"""Observer: Theorem 1 (Lyapunov), first-order consistency, convergence, the zoh floor."""

from beam_observer.core.beam import BeamParameters
from beam_observer.core.checks import sampling_check
from beam_observer.core.errors import ParameterError
from beam_observer.core.modal import build_system
from beam_observer.core.observer import Observer
from beam_observer.core.plant import input_vector, InputSignal, ModalPlant
from beam_observer.core.zoh import van_loan, zoh_matrices, ZohFlow
from beam_observer.studies.analysis import (
    exact_error, paper_initial_error, sampled_error, simulate_observer)
from beam_observer.studies.atlas import sampled_error_map, slowest_eigenvalue
from hypothesis import given, settings, strategies as st
import numpy as np
import pytest
from scipy.integrate import solve_ivp

DEFAULT = BeamParameters()
SINE = [InputSignal('sine', channel=0, amplitude=1.0, frequency=2.0)]


@pytest.fixture(scope='module')
def sys16():
    return build_system(DEFAULT, 16)


@pytest.fixture(scope='module')
def sys40():
    return build_system(DEFAULT, 40)


random_cases = st.tuples(
    st.floats(0.5, 3.0), st.floats(0.1, 0.9), st.floats(0.2, 3.0), st.floats(5.0, 200.0),
    st.floats(0.0, 5.0), st.floats(0.0, 1e4), st.integers(2, 10),
    st.lists(st.floats(1e-2, 50.0), min_size=3, max_size=3))


def _random_system(case, output_model='paper'):
    l, frac, rho, ei, m, kappa, n, _ = case
    p = BeamParameters(length=l, body_position=frac * l, linear_density=rho,
                       bending_stiffness=ei, body_mass=m, spring_stiffness=kappa,
                       sensor_positions=(0.05 * l, 0.61 * l if frac < 0.5 else 0.41 * l),
                       patch_starts=(), patch_ends=())
    return build_system(p, n, output_model)


@settings(max_examples=30)
@given(random_cases, st.sampled_from(['paper', 'physical']))
def test_theorem_1_exact_error_never_increases(case, output_model):
    """||e(t)||^2 of the exact error dynamics is non-increasing (Theorem 1)."""
    system = _random_system(case, output_model)
    gains = case[-1]
    e0 = np.random.default_rng(0).standard_normal(2 * system.n_modes)
    e = exact_error(system, gains, e0, 1e-3, 400)
    norm = np.sum(e ** 2, axis=1)
    assert np.all(np.diff(norm) <= 1e-12 * norm[:-1])


@settings(max_examples=30)
@given(random_cases, st.floats(1e-5, 0.05), st.sampled_from(['paper', 'physical']))
def test_sampled_error_never_increases(case, dt, output_model):
    """||e_k||^2 of method sampled is non-increasing for any h and gamma (discrete Theorem 1)."""
    system = _random_system(case, output_model)
    e0 = np.random.default_rng(1).standard_normal(2 * system.n_modes)
    norm = np.sum(sampled_error(system, case[-1], dt, e0, 300) ** 2, axis=1)
    assert np.all(np.diff(norm) <= 1e-12 * norm[:-1])


def test_lyapunov_identity_for_exact_error(sys16):
    """
    Energy balance: ||e(T)||^2 - ||e(0)||^2 = -2 int sum_s gamma_s (C e)_s^2 dt.

    An independent check of the matrix-exponential solution (conservation law of
    the proof of Theorem 1), with the integral by Simpson's rule on a fine grid.
    """
    system = sys16.truncated(6)
    gamma = np.array([0.5, 1.0, 2.0, 0.3, 0.7]) * 1e-3
    e0 = paper_initial_error(system)
    dt, n = 2e-5, 5000
    e = exact_error(system, gamma, e0, dt, n)
    ce = e[:, :system.n_modes] @ system.c1.T
    rate = 2 * np.sum(gamma * ce ** 2, axis=1)
    from scipy.integrate import simpson
    lost = simpson(rate, dx=dt)
    norm = np.sum(e ** 2, axis=1)
    assert norm[0] - norm[-1] == pytest.approx(lost, rel=1e-6)


def test_exact_error_matches_an_ode_solver_when_not_stiff(sys16):
    """expm-based e(t) equals a tight Radau solution on a non-stiff case (N = 4, small gains)."""
    system = sys16.truncated(4)
    gains = [1e-4] * 5
    m = system.error_generator(gains)
    e0 = paper_initial_error(system)
    ref = solve_ivp(lambda t, e: m @ e, (0, 0.5), e0, method='DOP853', rtol=1e-12, atol=1e-16)
    e = exact_error(system, gains, e0, 0.01, 50)[-1]
    np.testing.assert_allclose(e, ref.y[:, -1], rtol=1e-7, atol=1e-12)


def test_sampled_observer_equals_its_dense_error_map(sys16):
    """The O(rN) update (rotation + Woodbury) equals expm(A h) (I + h C^T Gamma C)^{-1}."""
    gains = [6.0, 1.0, 3.0, 0.5, 12.0]
    e0 = paper_initial_error(sys16)
    m = sampled_error_map(sys16, gains, 1e-3)
    dense = e0.copy()
    for _ in range(50):
        dense = m @ dense
    np.testing.assert_allclose(sampled_error(sys16, gains, 1e-3, e0, 50)[-1], dense,
                               rtol=1e-9, atol=1e-12 * np.abs(e0).max())


def _order(errors, steps):
    return np.polyfit(np.log(steps), np.log(errors), 1)[0]


def test_sampled_and_zoh_converge_at_first_order():
    """
    ||e_h(T) - e(T)|| = O(h) for both methods (fitted from three step sizes).

    Plant with nonzero state and a sine input; e(T) is the exact continuous
    error of ``error``.  Gains small enough that h is in the asymptotic range.
    """
    system = build_system(DEFAULT, 4)
    gains = np.array([2e-3, 1e-3, 1e-3, 1e-3, 1e-3])
    z0 = paper_initial_error(system) * 50.0
    t_end = 0.4
    e_exact = exact_error(system, gains, z0, t_end, 1)[-1]
    steps = np.array([2e-4, 1e-4, 5e-5])
    for method in ('sampled', 'zoh'):
        errs = []
        for h in steps:
            n = int(round(t_end / h))
            plant = ModalPlant(system, h, z0)
            obs = Observer(system, gains, h, method)
            for k in range(n):
                u = input_vector(SINE, system.n_inputs, plant.time)
                obs.step(plant.output(), u)
                plant.step(u)
            errs.append(np.linalg.norm((plant.state - obs.state) - e_exact))
        order = _order(errs, steps)
        assert 0.9 < order < 1.1, (method, errs, order)


def test_zoh_matrices_match_an_ode_solver():
    """Van Loan block: zbar(h) with y, u held equals a tight ODE solution (non-stiff case)."""
    system = build_system(DEFAULT, 3)
    gamma = np.full(5, 1e-3)
    h = 0.01
    phi, gu, gy = zoh_matrices(system, gamma, h)
    z0 = np.linspace(-1, 1, 6)
    y = np.array([0.3, -0.2, 0.1, 0.5, -0.4])
    u = np.array([1.0, -2.0, 0.5])
    f = system.gain_matrix(gamma)
    m = system.error_generator(gamma)
    rhs = system.b_matrix() @ u + f @ y
    ref = solve_ivp(lambda t, z: m @ z + rhs, (0, h), z0, method='DOP853', rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(phi @ z0 + gu @ u + gy @ y, ref.y[:, -1], rtol=1e-9, atol=1e-12)


def test_plant_flow_matches_an_ode_solver_and_conserves_energy(sys16):
    """The exact plant equals solve_ivp for held u, and |z|^2 is conserved for u = 0."""
    system = sys16.truncated(3)
    z0 = np.array([1.0, -0.5, 0.2, 0.0, 0.3, -0.1])
    u = np.array([2.0, -1.0, 0.5])
    plant = ModalPlant(system, 0.02, z0)
    plant.step(u)
    a, b = system.a_matrix(), system.b_matrix() @ u
    ref = solve_ivp(lambda t, z: a @ z + b, (0, 0.02), z0, method='DOP853', rtol=1e-12,
                    atol=1e-14)
    np.testing.assert_allclose(plant.state, ref.y[:, -1], rtol=1e-9, atol=1e-12)
    free = ModalPlant(sys16, 1e-3, paper_initial_error(sys16))
    e0 = free.energy()
    for _ in range(20000):
        free.step()
    assert abs(free.energy() / e0 - 1) < 1e-12


def test_default_beam_sampled_converges_zoh_stalls(sys16):
    """
    N = 16, gamma = 6, h = 1 ms, sine on the body force: sampled < 1e-20 by 20 s; zoh floors.

    The input must not matter: the sampled run equals the input-free error map.
    """
    e0 = paper_initial_error(sys16)
    gains = [6.0] * 5
    n = 20000
    t, sampled = simulate_observer(sys16, gains, 1e-3, n, 'sampled', plant_state=e0, signals=SINE)
    assert sampled[-1] < 1e-20 * sampled[0]
    assert np.all(np.diff(sampled) <= 1e-12 * sampled[:-1])
    free = np.sum(sampled_error(sys16, gains, 1e-3, e0, n) ** 2, axis=1)
    # equal up to the round-off of z - zbar with |z| = O(1) driven by the input
    np.testing.assert_allclose(sampled[::1000], free[::1000], rtol=1e-6, atol=1e-24 * sampled[0])
    _, zoh = simulate_observer(sys16, gains, 1e-3, n, 'zoh', plant_state=e0, signals=SINE)
    floor = zoh[-2000:] / zoh[0]
    # a floor: far above round-off, and no longer falling over the last 5 s
    assert floor.min() > 1e-8
    assert zoh[-1] > 0.5 * zoh[-5000]
    print(f'zoh floor: ||e||^2 / ||e(0)||^2 = {floor.mean():.3e} (sampled: '
          f'{sampled[-1] / sampled[0]:.3e})')


def test_default_beam_40_modes_sampled(sys40):
    """
    N = 40, gamma = 6, h = 1 ms: monotone decay at the predicted asymptotic rate.

    The slowest eigenvalue of the sampled error map has rate 0.0669 1/s for
    ||e|| (mode 4), so ||e_40||^2 / ||e_40(0)||^2 is about 6e-8 at 60 s (the
    1e-9 asked for at 60 s is not reachable with these gains) and falls below
    1e-9 by 100 s.  The ratio between 60 s and 100 s must match the rate
    predicted by the eigenvalues (an independent computation).
    """
    e0 = paper_initial_error(sys40)
    gains = [6.0] * 5
    norm = np.sum(sampled_error(sys40, gains, 1e-3, e0, 100000) ** 2, axis=1)
    rel = norm / norm[0]
    assert np.all(np.diff(norm) <= 1e-12 * norm[:-1])
    assert rel[60000] < 1e-7
    assert rel[100000] < 1e-9
    rate = slowest_eigenvalue(sys40, gains, 'sampled', 1e-3).rate
    observed = -np.log(norm[100000] / norm[60000]) / (2 * 40.0)
    assert observed == pytest.approx(rate, rel=0.02)


@pytest.mark.parametrize('gamma', [0.8, 6.0, 12.0])
def test_paper_observation_40_modes_decay_slower_than_16(sys16, sys40, gamma):
    """
    Section sec_simulations: ||e_40||^2 decays more slowly than ||e_16||^2 at large t.

    Both by the spectral abscissa and in the exact time-domain solution: at
    large t the relative error of N = 40 exceeds that of N = 16, and the gap
    keeps widening.
    """
    gains = [gamma] * 5
    assert slowest_eigenvalue(sys40, gains).rate < slowest_eigenvalue(sys16, gains).rate
    rel = {}
    for system in (sys16, sys40):
        e = exact_error(system, gains, paper_initial_error(system), 1.0, 200)
        norm = np.sum(e ** 2, axis=1)
        rel[system.n_modes] = norm / norm[0]
    assert rel[40][200] > rel[16][200]
    assert rel[40][200] / rel[16][200] > rel[40][100] / rel[16][100]


@pytest.mark.parametrize('n_modes, gamma', [(16, 0.8), (16, 6.0), (16, 12.0), (40, 0.8)])
def test_decay_rate_matches_the_exact_time_domain_slope(sys40, n_modes, gamma):
    """-max Re lambda(A - FC) equals the slope of log ||e(t)|| once asymptotic (400..1000 s)."""
    system = sys40.truncated(n_modes)
    gains = [gamma] * 5
    e = exact_error(system, gains, paper_initial_error(system), 2.0, 500)
    norm = np.sum(e ** 2, axis=1)
    slope = -np.log(norm[500] / norm[200]) / (2 * 600.0)
    assert slope == pytest.approx(slowest_eigenvalue(system, gains).rate, rel=1e-3)


def test_gains_are_validated_and_kept_on_refusal(sys16):
    obs = Observer(sys16, [6.0] * 5, 1e-3)
    with pytest.raises(ParameterError, match='^gains = '):      # its own argument's name
        obs.set_gains([6.0, -1.0, 6.0, 6.0, 6.0])
    with pytest.raises(ParameterError, match='5 values'):
        obs.set_gains([6.0] * 4)
    with pytest.raises(ParameterError):
        obs.set_gains([6.0, np.nan, 6.0, 6.0, 6.0])
    np.testing.assert_array_equal(obs.gamma, [6.0] * 5)


def test_bad_samples_raise_and_leave_the_state_untouched(sys16):
    obs = Observer(sys16, [6.0] * 5, 1e-3, initial_state=paper_initial_error(sys16))
    before = obs.state
    for y in ([np.nan] * 5, [1.0] * 4, [np.inf, 0, 0, 0, 0]):
        with pytest.raises(ValueError):
            obs.step(y)
    with pytest.raises(ValueError):
        obs.step([0.0] * 5, [np.nan, 0.0, 0.0])
    np.testing.assert_array_equal(obs.state, before)


def test_irregular_propagate_correct_equals_step(sys16):
    """propagate(tau) + correct(y) in pieces equals the nominal step sequence."""
    a = Observer(sys16, [6.0] * 5, 1e-3, initial_state=paper_initial_error(sys16))
    b = Observer(sys16, [6.0] * 5, 1e-3, initial_state=paper_initial_error(sys16))
    y = np.array([0.1, -0.2, 0.3, 0.0, 0.05])
    u = np.array([1.0, 0.0, 0.0])
    a.step(y, u)
    b.correct(y)
    b.propagate(4e-4, u)
    b.propagate(6e-4, u)
    np.testing.assert_allclose(a.state, b.state, rtol=1e-12, atol=1e-15)
    a.reset()
    np.testing.assert_array_equal(a.state, paper_initial_error(sys16))


def test_sampling_check_names_pathological_modes(sys16):
    """Step h = pi / omega_3 makes sin(omega_3 h) = 0; the check names mode 3."""
    h = np.pi / sys16.omega[2]
    c = sampling_check(sys16.omega, h)
    assert c.level == 'warn' and 3 in c.modes
    # two modes aliased: omega_2 h = 2 pi - omega_1 h
    h = 2 * np.pi / (sys16.omega[0] + sys16.omega[1])
    c = sampling_check(sys16.omega[:2], h)
    assert c.level == 'warn' and c.modes == (1, 2)
    assert sampling_check(sys16.omega, 1e-3).level == 'ok'


def test_pathological_sampling_really_stalls(sys16):
    """
    At h = pi / omega_1 or 2 pi / omega_1 the velocity part of mode 1 is never corrected.

    ``exp(A h)`` is ``-I`` or ``I`` on mode 1 and the injection changes only
    ``xi``, so ``eta_1`` maps to ``-eta_1`` or ``eta_1`` exactly at every step:
    ``|eta_1|`` stays 1 over 2000 steps, and the polished rate is 0.  At a
    non-pathological ``h = 1.1 pi / omega_1`` the same component falls below
    1e-40.
    """
    system = sys16.truncated(3)
    gains = [6.0] * 5
    e0 = np.array([1.0, 0.5, -0.5, 1.0, 0.3, 0.2])      # eta_1 = e0[3] = 1
    for h in (np.pi / system.omega[0], 2 * np.pi / system.omega[0]):
        assert sampling_check(system.omega, h).level == 'warn'
        eta_1 = sampled_error(system, gains, h, e0, 2000)[:, 3]
        assert np.all(np.abs(eta_1) >= 1.0 - 1e-12), h
        slow = slowest_eigenvalue(system, gains, 'sampled', h)
        assert abs(slow.rate) <= 1e-12 and slow.slowest_mode == 1
    h = 1.1 * np.pi / system.omega[0]
    assert sampling_check(system.omega, h).level == 'ok'
    eta_1 = sampled_error(system, gains, h, e0, 2000)[:, 3]
    assert abs(eta_1[-1]) < 1e-40
    assert slowest_eigenvalue(system, gains, 'sampled', h).rate > 0.1


@pytest.mark.parametrize('n_modes', [6, 16, 40])
def test_zoh_flow_matches_van_loan(n_modes):
    """The eigendecomposition step equals expm of the Van Loan block for any tau (9.6)."""
    system = build_system(DEFAULT, n_modes)
    gamma = np.full(system.n_outputs, 6.0)
    flow = ZohFlow(system, gamma)
    assert flow.modal, flow.reason
    rng = np.random.default_rng(n_modes)
    z = rng.standard_normal(2 * n_modes)
    y, u = rng.standard_normal(system.n_outputs), rng.standard_normal(system.n_inputs)
    # expm itself carries an error of order eps ||(A - F C) tau||: measured 1e-15 .. 4e-13
    # (N = 6), 5e-15 .. 1.3e-11 (N = 16), 6e-13 .. 1.2e-9 (N = 40) over these tau.
    tol = {6: 1e-12, 16: 1e-10, 40: 1e-8}[n_modes]
    for tau in (1e-5, 1e-4, 0.98e-3, 1e-3, 1.02e-3, 1e-2, 0.1):
        phi, gam_u, gam_y = van_loan(system, gamma, tau)
        ref = phi @ z + gam_u @ u + gam_y @ y
        out = flow.advance(z, y, u, tau)
        assert np.linalg.norm(out - ref) <= tol * np.linalg.norm(ref), tau
        mats = flow.matrices(tau)
        for got, want in zip(mats, (phi, gam_u, gam_y)):
            assert np.max(np.abs(got - want)) <= 10 * tol * np.max(np.abs(want)), tau
    assert flow.expm_calls == 0


def test_zoh_jittered_steps_need_no_matrix_exponential(sys16, monkeypatch):
    """A zoh observer fed a new step length every sample never calls expm (9.6)."""
    import beam_observer.core.zoh as zoh
    calls = []
    real = zoh.expm
    monkeypatch.setattr(zoh, 'expm', lambda m: calls.append(1) or real(m))
    gamma = np.full(5, 6.0)
    obs = Observer(sys16, gamma, 1e-3, 'zoh', initial_state=np.ones(32))
    setup = len(calls)
    rng = np.random.default_rng(3)
    y, u = rng.standard_normal(5), rng.standard_normal(3)
    taus = 1e-3 + rng.uniform(-20e-6, 20e-6, 50)
    for tau in taus:
        obs.step(y, u, tau)
    assert len(calls) == setup == 0
    ref = np.ones(32)
    for tau in taus:
        phi, gam_u, gam_y = van_loan(sys16, gamma, tau)
        ref = phi @ ref + gam_u @ u + gam_y @ y
    assert len(calls) == 50      # the count does see expm
    np.testing.assert_allclose(obs.state, ref, rtol=0, atol=1e-10 * np.max(np.abs(ref)))


def test_zoh_falls_back_on_expm_when_the_modes_are_not_usable():
    """Critical damping (a double eigenvalue): every new tau costs one expm, still exact."""
    system = build_system(DEFAULT, 1)
    w, k = system.omega[0], np.sum(system.c1[:, 0] ** 2)
    gamma = np.full(5, 2 * w / k)
    flow = ZohFlow(system, gamma)
    assert not flow.modal and flow.reason
    z, y, u = np.array([1.0, -0.5]), np.full(5, 0.1), np.array([1.0, 0.0, 0.0])
    for tau in (1e-3, 1.01e-3, 1e-3):
        phi, gam_u, gam_y = van_loan(system, gamma, tau)
        np.testing.assert_allclose(flow.advance(z, y, u, tau), phi @ z + gam_u @ u + gam_y @ y,
                                   rtol=1e-14)
    assert flow.expm_calls == 2
