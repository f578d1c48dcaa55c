"""Decay-rate atlas: shared points, closed-form limits, the high-N accuracy, the fit, the CLI."""

import csv
import json
import os

from beam_observer.cli import main
from beam_observer.core.beam import BeamParameters
from beam_observer.core.errors import ParameterError
from beam_observer.core.modal import build_system
from beam_observer.core.observer import injection_matrix
from beam_observer.studies.atlas import (
    decay_atlas, fit_power_law, log_grid, mode_dampings, sampled_error_map, slowest_eigenvalue)
from beam_observer.studies.noise_study import decay_rate as noise_decay_rate, error_map, luenberger
import numpy as np
import pytest
from scipy.linalg import expm

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CONFIG = os.path.join(ROOT, 'config', 'beam.yaml')
DEFAULT = BeamParameters()
H = 1e-3
# docs/performance.md "Results": sigma of ||e|| (1/s), limiting mode; exact, sampled at 1 ms.
README = {
    (6, 0.8): (7.752, 1, 6.235, 1), (6, 6.0): (1.310, 4, 6.035, 1),
    (6, 12.0): (0.6549, 4, 4.139, 1), (16, 0.8): (0.2829, 12, 0.2699, 1),
    (16, 6.0): (0.06739, 8, 1.192, 3), (16, 12.0): (0.03373, 8, 1.479, 3),
    (40, 0.8): (0.07794, 24, 0.03235, 4), (40, 6.0): (0.01571, 32, 0.06687, 4),
    (40, 12.0): (0.008403, 32, 0.1062, 4),
}


def expm_sampled_map(system, gains, h):
    """``exp(A h) (I + h C^T Gamma C)^{-1}`` from expm, independent of `sampled_error_map`."""
    n = system.n_modes
    correct = np.eye(2 * n)
    correct[:n, :n] -= injection_matrix(system.c1, np.asarray(gains, float), h) @ system.c1
    return expm(system.a_matrix() * h) @ correct


def dense_rate(matrix, n, to_rate):
    """Rate and limiting mode from the dense eigenpairs (the test's independent check)."""
    values, vectors = np.linalg.eig(matrix)
    i = int(np.argmin([to_rate(v) for v in values]))
    v = vectors[:, i]
    return to_rate(values[i]), int(np.argmax(np.abs(v[:n]) ** 2 + np.abs(v[n:]) ** 2)) + 1


@pytest.fixture(scope='module')
def shared():
    return decay_atlas(DEFAULT, [6, 16, 40], [0.8, 6.0, 12.0], H, ('paper',))


def test_atlas_reproduces_the_model_rates_at_the_shared_points(shared):
    """Same rates and limiting modes as the dense eigenpairs and docs/performance.md."""
    full = build_system(DEFAULT, 40)
    for i, n in enumerate(shared.modes):
        system = full.truncated(int(n))
        for k, g in enumerate(shared.gammas):
            gains = [g] * system.n_outputs
            exact = dense_rate(system.error_generator(gains), system.n_modes,
                               lambda v: -v.real)
            sampled = dense_rate(expm_sampled_map(system, gains, H), system.n_modes,
                                 lambda v: -np.log(abs(v)) / H)
            # The dense solver itself is off by ~2e-6 at N = 40, gamma = 12 (see below).
            assert shared.rate[0, 0, i, k] == pytest.approx(exact[0], rel=1e-5)
            assert shared.rate[0, 1, i, k] == pytest.approx(sampled[0], rel=1e-8)
            assert shared.slowest_mode[0, 0, i, k] == exact[1]
            assert shared.slowest_mode[0, 1, i, k] == sampled[1]
            ref = README[(int(n), float(g))]
            assert shared.rate[0, 0, i, k] == pytest.approx(ref[0], rel=6e-4)
            assert shared.rate[0, 1, i, k] == pytest.approx(ref[2], rel=6e-4)
            assert (shared.slowest_mode[0, 0, i, k], shared.slowest_mode[0, 1, i, k]) == \
                (ref[1], ref[3])
    assert shared.refined.all()


def test_structured_sampled_map_equals_the_expm_one():
    """The one sampled error map (rotations) equals expm(A h) times the injection step."""
    system = build_system(DEFAULT, 12)
    gamma = np.array([0.5, 1.0, 2.0, 4.0, 8.0])
    assert np.allclose(sampled_error_map(system, gamma, H), expm_sampled_map(system, gamma, H),
                       atol=1e-12)


@pytest.mark.parametrize('output_model', ['paper', 'physical'])
@pytest.mark.parametrize('gamma', [0.01, 1.0, 300.0])
def test_one_mode_closed_form(output_model, gamma):
    """N = 1: lambda^2 + k lambda + omega^2 = 0 and mu^2 - cos(w h)(1 + p) mu + p = 0."""
    system = build_system(DEFAULT, 1, output_model)
    w = system.omega[0]
    k = gamma * np.sum(system.c1[:, 0] ** 2)
    disc = k * k - 4 * w * w
    exact = k / 2 if disc < 0 else (k - np.sqrt(disc)) / 2
    p = 1.0 / (1.0 + H * k)
    c = np.cos(w * H)
    mu = np.roots([1.0, -c * (1 + p), p])
    sampled = -np.log(np.abs(mu).max()) / H
    gains = [gamma] * system.n_outputs
    assert slowest_eigenvalue(system, gains).rate == pytest.approx(exact, rel=1e-10)
    rate = slowest_eigenvalue(system, gains, 'sampled', H).rate
    assert rate == pytest.approx(sampled, rel=1e-9)


def test_small_gain_limit_is_first_order_perturbation():
    """Small gamma: Re lambda_j = -gamma sum_s c_sj^2 / 2 + O(gamma^2); the rate is their min."""
    system = build_system(DEFAULT, 16, 'physical')
    gamma = 1e-4
    predicted = gamma * np.min(np.sum(system.c1 ** 2, axis=0)) / 2
    rate = slowest_eigenvalue(system, [gamma] * system.n_outputs).rate
    assert rate == pytest.approx(predicted, rel=1e-3)
    damp = -mode_dampings(system, [gamma] * system.n_outputs).real
    assert np.sort(damp) == pytest.approx(np.sort(gamma * np.sum(system.c1 ** 2, 0) / 2),
                                          rel=1e-3)


def test_high_mode_count_is_polished_to_the_50_digit_value():
    """
    N = 200, paper outputs, gamma = 6: ``A - F C`` has entries ~3e11.

    The reference was computed once with mpmath at 50 digits (Newton on the
    same secular determinant, float64 omega and C1 taken as exact); the dense
    LAPACK value was 2.09e-4 (6 % off) on the machine that wrote this test.
    """
    system = build_system(DEFAULT, 200)
    s = slowest_eigenvalue(system, [6.0] * system.n_outputs)
    assert s.refined
    assert s.rate == pytest.approx(2.23220259012164e-4, rel=1e-7)
    assert s.slowest_mode == 200
    # The polished eigenvalue is an eigenvalue: the smallest singular value of
    # (A - F C) - lambda I is tiny relative to the matrix.
    g = system.error_generator([6.0] * system.n_outputs)
    sv = np.linalg.svd(g - s.eigenvalue * np.eye(g.shape[0]), compute_uv=False)
    assert sv[-1] < 1e-12 * sv[0]


def test_mode_dampings_contain_the_rate():
    system = build_system(DEFAULT, 30)
    gains = [6.0] * system.n_outputs
    lam = mode_dampings(system, gains)
    assert -lam.real.max() == pytest.approx(slowest_eigenvalue(system, gains).rate, rel=1e-9)


def test_fit_power_law_finds_exponent_and_range():
    n = np.arange(1, 201)
    fit = fit_power_law(n, 3.0 * n ** -2.5)
    assert fit.exponent == pytest.approx(-2.5, abs=1e-9)
    assert (fit.n_lo, fit.n_hi) == (8, 200) and fit.max_factor == pytest.approx(1.0)
    assert all(s == pytest.approx(-2.5) for _, _, s in fit.local)
    knee = np.where(n < 50, 1.0 / n, 50.0 ** 2 / n ** 3)
    fit = fit_power_law(n, knee)
    assert fit.exponent == pytest.approx(-3.0, abs=0.1)
    assert 30 <= fit.n_lo <= 60 and fit.max_factor <= 1.5


def test_log_grid():
    assert log_grid('0.1:10:3').tolist() == pytest.approx([0.1, 1.0, 10.0])
    assert log_grid('0.1:10:3,6').tolist() == pytest.approx([0.1, 1.0, 6.0, 10.0])
    assert log_grid([12, 0.8]).tolist() == [0.8, 12.0]
    for bad in ('1:0.1:3', 'x', '0,1', '-1'):
        with pytest.raises(ParameterError):
            log_grid(bad)


def test_cli_atlas_writes_csv_fits_and_plots(tmp_path, capsys):
    out = tmp_path / 'atlas.csv'
    rc = main(['decay', '--config', CONFIG, '--atlas', '--modes-max', '12', '--gains-grid',
               '0.8,6', '--output-models', 'paper', 'physical', '--csv', str(out), '--plot',
               str(tmp_path / 'a.png'), '--fit-plot', str(tmp_path / 'f.png'), '--quiet'])
    assert rc == 0
    rows = list(csv.DictReader(open(out)))
    assert len(rows) == 2 * 2 * 12 * 2
    pick = [r for r in rows if r['output_model'] == 'paper' and r['method'] == 'exact'
            and r['modes'] == '6' and r['gamma'] == '6.0']
    assert float(pick[0]['rate']) == pytest.approx(1.310, rel=1e-3)
    assert pick[0]['slowest_mode'] == '4'
    fits = list(csv.DictReader(open(tmp_path / 'atlas_fits.csv')))
    assert len(fits) == 2 * 2 * 2 and all(np.isfinite(float(f['exponent'])) for f in fits)
    assert (tmp_path / 'a.png').stat().st_size > 10000
    assert (tmp_path / 'f.png').stat().st_size > 10000
    assert 'exponent' in capsys.readouterr().out


def test_cli_decay_without_atlas_still_needs_modes_and_gains(capsys):
    assert main(['decay', '--config', CONFIG, '--gains', '6']) == 2
    assert '--modes' in capsys.readouterr().err


def _decay_json(capsys, *args):
    assert main(['decay', '--config', CONFIG, '--json', '--quiet', *args]) == 0
    return json.loads(capsys.readouterr().out)


def test_decay_command_equals_the_atlas_at_200_modes(capsys):
    """
    11.1: ``decay --modes 200 --gains 6`` prints the polished rate, not the dense one.

    Before, the command went through dense ``eig`` and printed sigma =
    0.000213158 (4.5 % low) while ``decay --atlas`` and the 50-digit value say
    2.2322e-4.
    """
    assert main(['decay', '--config', CONFIG, '--modes', '200', '--gains', '6']) == 0
    captured = capsys.readouterr()
    assert ' 0.00022322 ' in captured.out and '0.000213' not in captured.out
    assert 'warning' not in captured.err
    row, = _decay_json(capsys, '--modes', '200', '--gains', '6')
    assert row['refined'] and row['slowest_mode'] == 200
    assert row['rate'] == pytest.approx(2.23220259012164e-4, rel=1e-7)
    atlas = decay_atlas(DEFAULT, [200], [6.0], H, ('paper',), ('exact',))
    assert row['rate'] == pytest.approx(atlas.rate[0, 0, 0, 0], rel=1e-6)
    assert abs(atlas.dense_rate[0, 0, 0, 0] - row['rate']) > 0.01 * row['rate']


def test_decay_atlas_tune_and_noise_report_one_rate(tmp_path, capsys):
    """``decay``, ``decay --atlas``, ``tune`` and ``noise`` agree (one implementation each)."""
    out = tmp_path / 'atlas.csv'
    assert main(['decay', '--config', CONFIG, '--atlas', '--modes-max', '12', '--gains-grid',
                 '6', '--output-models', 'paper', '--csv', str(out), '--plot',
                 str(tmp_path / 'a.png'), '--fit-plot', str(tmp_path / 'f.png'),
                 '--quiet']) == 0
    capsys.readouterr()
    atlas = {(r['method'], int(r['modes'])): float(r['rate']) for r in csv.DictReader(open(out))}
    exact = _decay_json(capsys, '--modes', '4', '12', '--gains', '6')
    sampled = _decay_json(capsys, '--modes', '4', '12', '--gains', '6', '--method', 'sampled',
                          '--dt', str(H))
    for e, s in zip(exact, sampled):
        assert e['rate'] == pytest.approx(atlas[('exact', e['modes'])], rel=1e-12)
        assert s['rate'] == pytest.approx(atlas[('sampled', s['modes'])], rel=1e-12)
    # tune: its "gamma = 6" line is the same number
    assert main(['tune', '--config', CONFIG, '--modes', '4', '--starts', '1', '--quiet',
                 '--output', str(tmp_path / 'g.yaml')]) == 0
    line, = [x for x in capsys.readouterr().out.splitlines() if 'gamma = 6:' in x]
    assert float(line.split(':')[1].split()[0]) == pytest.approx(exact[0]['rate'], rel=1e-5)
    # noise: the Luenberger rate and error map are the sampled ones
    system = build_system(DEFAULT, 12)
    obs = luenberger(system, [6.0] * system.n_outputs, H)
    assert noise_decay_rate(obs) == pytest.approx(atlas[('sampled', 12)], rel=1e-12)
    np.testing.assert_array_equal(error_map(obs)[0], sampled_error_map(system, obs.gamma, H))
