"""Steady-state Kalman filter: Riccati solution, optimality, Monte Carlo vs theory, interface."""

import os

from beam_observer.cli import main
from beam_observer.config.settings import Settings
from beam_observer.core.beam import BeamParameters
from beam_observer.core.errors import ParameterError
from beam_observer.core.kalman import discrete_model, kalman_design, KalmanObserver
from beam_observer.core.modal import build_system
from beam_observer.core.observer import METHODS, Observer
from beam_observer.core.plant import ModalPlant
from beam_observer.studies.analysis import paper_initial_error
from beam_observer.studies.design import tune_gains
from beam_observer.studies.noise_study import (
    compare, error_map, luenberger, mean_square_std, steady_covariance)
import numpy as np
import pytest

H = 1e-3
SIGMA_V = np.array([1e-5, 1e-4, 1e-4, 1e-4, 1e-4])   # m, then 1/m (physical outputs)
SIGMA_W = 0.1                                        # N


@pytest.fixture(scope='module')
def sys6():
    return build_system(BeamParameters(), 6, 'physical')


@pytest.fixture(scope='module')
def kf6(sys6):
    return KalmanObserver(sys6, H, SIGMA_V, SIGMA_W)


def _sda(a, g, h, iterations=80):
    """
    Structured doubling for ``X = A^T X (I + G X)^{-1} A + H``, independent of scipy's DARE.

    A_{k+1} = A_k (I + G_k H_k)^{-1} A_k, G_{k+1} = G_k + A_k (I + G_k H_k)^{-1} G_k A_k^T,
    H_{k+1} = H_k + A_k^T H_k (I + G_k H_k)^{-1} A_k; H_k -> X quadratically.
    """
    eye = np.eye(a.shape[0])
    for _ in range(iterations):
        w = np.linalg.inv(eye + g @ h)
        a, g, h = a @ w @ a, g + a @ w @ g @ a.T, h + a.T @ h @ w @ a
    return h


@pytest.mark.parametrize('output_model', ['physical', 'paper'])
def test_gain_solves_the_riccati_equation(output_model):
    system = build_system(BeamParameters(), 4, output_model)
    sv = SIGMA_V if output_model == 'physical' else np.full(5, 1e-3)
    phi, g, p, k = kalman_design(system, H, sv, SIGMA_W)
    c, r, q = system.c_matrix(), np.diag(sv ** 2), SIGMA_W ** 2 * np.outer(g, g)
    resid = phi @ p @ phi.T - phi @ p @ c.T @ np.linalg.solve(c @ p @ c.T + r, c @ p @ phi.T) \
        + q - p
    assert np.abs(resid).max() <= 1e-8 * np.abs(p).max()
    assert np.allclose(p, p.T) and np.linalg.eigvalsh(p).min() > -1e-12 * np.abs(p).max()
    assert np.abs(np.linalg.eigvals(phi @ (np.eye(8) - k @ c))).max() < 1
    # Independent solver (doubling on the dual problem A = Phi^T, G = C^T R^-1 C, H = Q).
    x = _sda(phi.T, c.T @ np.linalg.solve(r, c), q)
    assert np.allclose(x, p, rtol=1e-6, atol=1e-9 * np.abs(p).max())
    assert k == pytest.approx(p @ c.T @ np.linalg.inv(c @ p @ c.T + r), rel=1e-9, abs=1e-12)


def test_kalman_covariance_is_the_smallest(sys6, kf6):
    """Trace of P_kalman <= that of P_luenberger for any gains; Lyapunov and Riccati P agree."""
    p_kf = steady_covariance(kf6, SIGMA_V, SIGMA_W)
    assert np.abs(p_kf - kf6.covariance).max() <= 1e-6 * np.abs(kf6.covariance).max()
    tuned = tune_gains(sys6, 'sampled', H, starts=3).gains
    for gains in ([0.8] * 5, [6.0] * 5, [300.0] * 5, tuned):
        p_l = steady_covariance(luenberger(sys6, gains, H), SIGMA_V, SIGMA_W)
        assert np.trace(p_kf) < np.trace(p_l)
        # PSD order, not just the trace: P_L - P_KF >= 0.
        assert np.linalg.eigvalsh(p_l - p_kf).min() > -1e-9 * np.abs(p_l).max()


def test_monte_carlo_matches_theory_and_kalman_is_not_worse(sys6):
    """
    White noise, one noise sequence for both; tolerance from the run length.

    Each measured mean square must lie within 4 standard deviations of its
    steady-state trace, the deviation being `mean_square_std` of the run
    length; and the Kalman figure may exceed the Luenberger one by at most
    the sum of the two deviations (times 4).
    """
    obs = {'kalman': KalmanObserver(sys6, H, SIGMA_V, SIGMA_W),
           'luenberger': luenberger(sys6, [300.0] * 5, H)}
    res = compare(sys6, H, obs, SIGMA_V, SIGMA_W, n_steps=30000, burn_in=2000, seed=3)
    kf, lu = res
    for r in res:
        assert abs(r.measured_ms - r.theory_ms) <= 4 * r.theory_std, r
        assert r.theory_std < 0.05 * r.theory_ms      # the run is long enough to mean something
    assert kf.measured_ms <= lu.measured_ms + 4 * (kf.theory_std + lu.theory_std)
    assert kf.theory_ms < lu.theory_ms


def test_mean_square_std_matches_independent_batches():
    """The run-length tolerance predicts the scatter of averages of a simulated scalar AR(1)."""
    a, q, n = 0.9, 1.0, 400
    p = q / (1 - a * a)
    predicted = mean_square_std(np.array([[a]]), np.array([[p]]), n)
    rng = np.random.default_rng(1)
    runs = 2000
    e = rng.standard_normal(runs) * np.sqrt(p)
    acc = np.zeros(runs)
    for _ in range(n):
        e = a * e + rng.standard_normal(runs) * np.sqrt(q)
        acc += e * e
    assert np.std(acc / n) == pytest.approx(predicted, rel=0.1)


def test_converges_on_noise_free_data(sys6, kf6):
    plant = ModalPlant(sys6, H, paper_initial_error(sys6))
    kf6.reset()
    e0 = np.sum(plant.state ** 2)
    for _ in range(3000):
        kf6.step(plant.output())
        plant.step()
    assert np.sum((plant.state - kf6.state) ** 2) < 1e-10 * e0


def test_interface_matches_observer(sys6, kf6):
    assert kf6.method == 'kalman' and 'kalman' not in METHODS
    z0 = np.linspace(-1, 1, 12)
    kf6.reset(z0)
    before = kf6.state
    for bad in (np.zeros(4), np.array([0, 0, np.nan, 0, 0])):
        with pytest.raises(ValueError):
            kf6.step(bad)
        with pytest.raises(ValueError):
            kf6.correct(bad)
    with pytest.raises(ValueError):
        kf6.step(np.zeros(5), u=np.zeros(2))
    with pytest.raises(ValueError):
        kf6.propagate(-1.0)
    assert np.array_equal(kf6.state, before)
    y, u = np.arange(5.0) * 1e-3, np.array([1.0, 0.5, -0.5])
    assert np.allclose(kf6.innovation(y), y - sys6.c1 @ kf6.xi)
    kf6.step(y, u)
    stepped = kf6.state
    kf6.reset(z0)
    kf6.correct(y)
    kf6.propagate(H, u)
    assert np.allclose(kf6.state, stepped)
    # Prediction is the exact flow, the same as Observer's.
    obs = Observer(sys6, [6.0] * 5, H, initial_state=z0)
    kf6.reset(z0)
    obs.propagate(0.0123, u)
    kf6.propagate(0.0123, u)
    assert np.allclose(kf6.state, obs.state)
    # correct(weight=...) uses the steady-state gain designed for that spacing.
    kf6.reset(z0)
    kf6.correct(y, weight=2 * H)
    k2 = kalman_design(sys6, 2 * H, kf6.measurement_sigma, kf6.process_sigma)[3]
    assert np.allclose(kf6.state, z0 + k2 @ (y - sys6.c1 @ z0[:6]))
    phi, g = discrete_model(sys6, H)
    assert np.allclose(error_map(kf6)[0], phi @ (np.eye(12) - kf6.gain @ sys6.c_matrix()))


@pytest.mark.parametrize('sv, sw', [(0.0, 0.1), ([1e-3] * 4, 0.1), (np.nan, 0.1), (1e-3, 0.0),
                                    (1e-3, -1.0), (1e-3, np.inf), ('x', 0.1)])
def test_bad_noise_levels_are_parameter_errors(sys6, kf6, sv, sw):
    with pytest.raises(ParameterError):
        KalmanObserver(sys6, H, sv, sw)
    gain = kf6.gain.copy()
    with pytest.raises(ParameterError):
        kf6.set_noise(sv, sw)
    assert np.array_equal(kf6.gain, gain)


def test_bad_construction(sys6):
    with pytest.raises(ParameterError):
        KalmanObserver(sys6, 0.0, 1e-3, 0.1)
    with pytest.raises(ValueError):
        KalmanObserver(sys6, H, 1e-3, 0.1, initial_state=np.zeros(5))


def test_settings_offer_kalman():
    st = Settings({'observer.method': 'kalman', 'observer.kalman.measurement_sigma': [1e-4],
                   'observer.kalman.process_sigma': 0.5})
    assert st['observer.method'] == 'kalman'
    for bad in ({'observer.kalman.measurement_sigma': [0.0]},
                {'observer.kalman.measurement_sigma': [1e-3, 1e-3]},
                {'observer.kalman.process_sigma': 0.0},
                {'observer.method': 'extended'}):
        with pytest.raises(ParameterError) as err:
            Settings(bad)
        assert next(iter(bad)) in str(err.value)


def test_noise_cli_table_and_plot(tmp_path, capsys):
    config = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                          'config', 'beam.yaml')
    out, png = tmp_path / 'n.csv', tmp_path / 'n.png'
    rc = main(['noise', '--config', config, '--modes', '3', '--sigma', '1e-3', '--t-end', '3',
               '--burn-in', '1', '--starts', '3', '--quiet', '--csv', str(out), '--plot',
               str(png)])
    assert rc == 0
    rows = out.read_text().splitlines()
    assert rows[0].startswith('modes,observer,rms_measured') and len(rows) == 5
    kalman = [r.split(',') for r in rows if ',kalman,' in r][0]
    assert float(kalman[2]) == pytest.approx(float(kalman[3]), rel=0.3)
    assert png.stat().st_size > 10000
    assert main(['noise', '--config', config, '--modes', '3', '--sigma', '0', '--quiet']) == 2


CONFIG = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), 'config',
                      'beam.yaml')


def test_kalman_after_a_step_command_is_back_at_its_floor_before_the_sampled_observer():
    """
    Issue 23.4: the shipped noise model on the shipped 100-mode lossless plant, a 2 N step.

    The plant (``plant.modes: 100``, the 1 N 2 Hz sine), the sampled observer
    and the Kalman filter of ``config/beam.yaml`` on the same samples and
    inputs; at ``T1`` the known command ``[2, 0, 0]`` is added (on
    ``inputs``, as the plant publishes it).  On the matched plant the filter
    does not notice the step at all (the known input is propagated through
    ``B1`` exactly); on the 100-mode plant the unmodelled modes put about
    0.03 (before) and 0.08 (after the step) RMS into the curvature outputs,
    30 to 80 times the old ``measurement_sigma`` of 1e-3: a filter told
    those outputs are exact fed the spillover into the estimate (``||e||^2``
    1e-5..1e-4 before the step, 1.5e-3 after, for good).  With the shipped
    noise model the filter must reach, within the time the sampled observer
    needs to settle after the step, the sampled observer's post-step floor;
    and its pre-step floor must be no worse than the sampled one's.
    """
    from beam_observer.config.settings import load_parameter_file
    from beam_observer.core.estimator import make_observer
    from beam_observer.core.plant import input_vector
    from beam_observer.core.projection import build_plant
    from beam_observer.studies.spillover import floor
    values = load_parameter_file(CONFIG, 'observer_node')
    assert values['plant.modes'] == 100 and values['plant.damping_ratio'] == 0
    st = Settings(values)
    dt = 1.0 / st['plant.rate']
    setup = build_plant(st, dt, st['plant.initial_condition'])
    plant, system = setup.plant, st.system()
    sampled = make_observer(system, Settings({**values, 'observer.method': 'sampled'}))
    kalman = make_observer(system, Settings({**values, 'observer.method': 'kalman'}))
    assert isinstance(kalman, KalmanObserver)
    signals = [st.input_signal()]
    t1, t2, every = 4.0, 7.0, 10
    step = np.array([2.0, 0.0, 0.0])
    rows = []
    for k in range(int(round(t2 / dt))):
        u = input_vector(signals, plant.system.n_inputs, plant.time)
        if plant.time >= t1 - 1e-12:
            u = u + step
        y = plant.output()
        sampled.step(y, u)
        kalman.step(y, u)
        plant.step(u)
        if (k + 1) % every == 0:
            truth = setup.true_state()
            rows.append((plant.time, setup.measures(truth, sampled.state).e_norm_sq,
                         setup.measures(truth, kalman.state).e_norm_sq))
    t, e_s, e_k = np.array(rows).T
    before = (t > t1 - 1.0) & (t <= t1)
    assert np.median(e_k[before]) <= np.median(e_s[before]), (e_k[before], e_s[before])
    after = t > t1
    floor_s = floor(e_s[after])
    # the sampled observer's settling: from the step to the last excursion above 3x its floor
    above = t[after][e_s[after] > 3 * floor_s]
    settle = (above[-1] if above.size else t1) - t1
    assert settle < t2 - t1 - 1.0, settle          # it does settle inside the record
    late = t > t1 + settle
    assert np.max(e_k[late]) <= 3 * floor_s, (settle, floor_s, np.max(e_k[late]))
    # the filter saw the step: its error rose, then came back (not only the floor)
    assert np.max(e_k[after]) > 2 * np.median(e_k[before])


def test_kalman_on_the_matched_plant_ignores_a_known_step_command():
    """The known input goes through ``B1`` in the prediction: a step leaves the error falling."""
    system = build_system(BeamParameters(), 8, 'paper')
    plant = ModalPlant(system, H, paper_initial_error(system))
    kf = KalmanObserver(system, H, [1e-3], 0.1)
    errors = []
    for k in range(3000):
        u = np.array([2.0, 0.0, 0.0]) if k >= 1000 else np.zeros(3)
        kf.step(plant.output(), u)
        plant.step(u)
        e = plant.state - kf.state
        errors.append(e @ e)
    assert errors[999] < 1e-9 * errors[0]
    assert errors[-1] < 1e-6 * errors[999]        # no jump at the step: it keeps falling
    assert max(errors[1000:1100]) <= errors[999]
