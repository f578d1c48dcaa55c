"""Gain design: tuned gains beat uniform ones where they must; asymptotes of sigma(gamma)."""

import os

from beam_observer.cli import main
from beam_observer.config.settings import load_parameter_file, Settings
from beam_observer.core.beam import BeamParameters
from beam_observer.core.modal import build_system, ModalSystem
from beam_observer.studies.atlas import slowest_eigenvalue
from beam_observer.studies.design import best_uniform_gamma, tune_gains, yaml_snippet
import numpy as np
import pytest
from scipy.optimize import brentq

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CONFIG = os.path.join(ROOT, 'config', 'beam.yaml')
OMEGA = np.array([10.0, 14.0])
SCALES = np.array([1.0, 1000.0])


def _two_sensors():
    """Sensor s sees mode s only, with coefficients 1 and 1000 (e.g. m and mm)."""
    return ModalSystem(OMEGA, np.zeros((2, 1)), np.diag(SCALES), output_names=('a', 'b'))


def _block_rate(k, w):
    """Rate of one mode with damping k: roots of lambda^2 + k lambda + w^2 (no cancellation)."""
    disc = k * k - 4 * w * w
    return k / 2 if disc < 0 else 2 * w * w / (k + np.sqrt(disc))


def test_tuned_gains_reach_the_analytic_optimum_where_uniform_cannot():
    """
    Decoupled modes: sigma = min_j rate(gamma_j c_j^2, omega_j).

    Each mode is fastest at critical damping ``gamma_j c_j^2 = 2 omega_j``
    (rate ``omega_j``), so the optimum is ``min omega = 10`` at ``gamma =
    (20, 2.8e-5)``.  One gain for both outputs cannot damp both: the best
    uniform gain balances an underdamped mode 1 against an overdamped mode 2.
    """
    system = _two_sensors()
    result = tune_gains(system, starts=3)
    assert result.rate == pytest.approx(OMEGA.min(), rel=2e-3)
    # The optimum is a double root (critical damping, a defective eigenvalue): there a
    # rounding error delta in the matrix moves the computed eigenvalue by sqrt(delta w),
    # so the numerically evaluated rate can exceed min(omega) by about sqrt(eps) relative
    # (1.2e-8 seen with numpy 2.4.6 / scipy 1.17.1), and no more than a few times that.
    assert result.rate <= OMEGA.min() * (1 + 8 * np.sqrt(np.finfo(float).eps))
    # Evaluated in closed form at the tuned gains (no eigenvalue solver), the rate never
    # exceeds the analytic optimum, to rounding.
    analytic = min(_block_rate(g * c ** 2, w) for g, c, w in zip(result.gains, SCALES, OMEGA))
    assert analytic <= OMEGA.min() * (1 + 1e-12)
    assert analytic == pytest.approx(OMEGA.min(), rel=2e-3)
    assert result.gains[0] == pytest.approx(2 * OMEGA[0] / SCALES[0] ** 2, rel=2e-2)
    # Mode 2 only needs to be at least as fast as mode 1: any gain in the band
    # where rate(gamma_2 c_2^2, 14) >= 10 is optimal.
    assert _block_rate(result.gains[1] * SCALES[1] ** 2, OMEGA[1]) >= OMEGA.min() * (1 - 2e-3)

    # Best uniform gain, independently: rate_1 rises, rate_2 falls; they cross.
    def gap(log_g):
        g = np.exp(log_g)
        return _block_rate(g * SCALES[0] ** 2, OMEGA[0]) - _block_rate(g * SCALES[1] ** 2,
                                                                       OMEGA[1])
    g_star = np.exp(brentq(gap, np.log(1e-4), np.log(1.0), xtol=1e-14))
    uniform = _block_rate(g_star * SCALES[0] ** 2, OMEGA[0])
    assert result.uniform_gamma == pytest.approx(g_star, rel=1e-3)
    assert result.uniform_rate == pytest.approx(uniform, rel=1e-5)
    assert result.rate > 500 * result.uniform_rate
    assert result.paper_rate == pytest.approx(min(_block_rate(6 * SCALES[0] ** 2, OMEGA[0]),
                                                  _block_rate(6 * SCALES[1] ** 2, OMEGA[1])))


def test_tuned_sampled_gains_beat_uniform_ones():
    system = _two_sensors()
    result = tune_gains(system, 'sampled', 1e-3, starts=3)
    assert result.rate > 50 * result.uniform_rate
    assert result.rate == pytest.approx(slowest_eigenvalue(system, result.gains, 'sampled',
                                                           1e-3).rate)
    assert result.rate <= OMEGA.min() * 1.01


def test_rate_is_not_monotone_in_gamma():
    """Slope +1 at small gamma (first-order damping), -1 at large gamma (pinning)."""
    system = build_system(BeamParameters(), 6)

    def rate(g):
        return slowest_eigenvalue(system, [g] * system.n_outputs).rate

    assert rate(1e-4) / rate(1e-5) == pytest.approx(10, rel=1e-3)
    assert rate(1e5) / rate(1e4) == pytest.approx(0.1, rel=1e-2)
    g_best, best = best_uniform_gamma(system)
    assert 1e-2 < g_best < 1e2
    assert best > 10 * rate(1e-2) and best > 10 * rate(1e3)


def test_tune_cli_writes_a_snippet_the_settings_accept(tmp_path, capsys):
    out = tmp_path / 'gains.yaml'
    rc = main(['tune', '--config', CONFIG, '--modes', '4', '--starts', '3', '--quiet',
               '--output', str(out)])
    assert rc == 0
    text = capsys.readouterr().out
    assert 'best uniform' in text and 'gamma = 6' in text
    values = load_parameter_file(str(out))
    st = Settings({**load_parameter_file(CONFIG), **values, 'modes': 4})
    system = st.system()
    tuned = slowest_eigenvalue(system, st.gains).rate
    uniform = best_uniform_gamma(system)[1]
    assert tuned >= uniform
    assert f'{tuned:.6g} 1/s tuned' in out.read_text()


def test_yaml_snippet_lists_every_output():
    system = _two_sensors()
    result = tune_gains(system, starts=3)
    text = yaml_snippet(result, system, 'exact')
    assert 'gains: [' in text and '# a, b' in text
