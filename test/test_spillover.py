"""Projection of the truth on the observer's modes and the three error measures (issue 12)."""

from beam_observer.config.settings import Settings
from beam_observer.core.projection import (
    deflection_error, deflection_grid, error_norm_sq, ErrorMeasures, paper_start, Projection,
    state_error_sq)
import numpy as np
import pytest
import scipy.integrate

ST = Settings()
OBS100 = ST.system(100)


def test_matched_projection_is_the_identity():
    plant = ST.plant_system()
    z = paper_start(plant.omega)
    exact = Projection(OBS100.spectrum, plant)
    assert exact.matched and np.array_equal(exact(z), z)
    quad = Projection(OBS100.spectrum, plant, exact_if_matched=False)
    assert not quad.matched
    assert np.abs(quad.matrix - np.eye(100)).max() < 1e-10   # orthonormality, by quadrature
    np.testing.assert_allclose(quad(z), z, rtol=0, atol=1e-8 * np.abs(z).max())


@pytest.mark.parametrize('override', [{'plant.beam.bending_stiffness': 36.46 * 1.04},
                                      {'plant.beam.body_mass': 0.55,
                                       'plant.beam.body_position': 1.39}])
def test_mismatched_projection_reproduces_the_field_between_grid_points(override):
    """w(x) of a 40-mode mismatched plant, re-expanded in 160 observer modes, off the grid."""
    plant = Settings(override).plant_system(40)
    obs = ST.system(160)
    proj = Projection(obs.spectrum, plant)
    assert not proj.matched
    z = paper_start(plant.omega)
    zo = proj(z)
    x = np.linspace(0.013, 1.87, 97)       # not the 64-point grid
    w_plant = (z[:40] / plant.omega) @ plant.spectrum.shapes(x)
    v_plant = z[40:] @ plant.spectrum.shapes(x)
    w_obs = (zo[:160] / obs.omega) @ obs.spectrum.shapes(x)
    v_obs = zo[160:] @ obs.spectrum.shapes(x)
    assert np.abs(w_obs - w_plant).max() < 1e-5 * np.abs(w_plant).max()
    assert np.abs(v_obs - v_plant).max() < 3e-3 * np.abs(v_plant).max()


def _random_state(rng, m):
    return rng.standard_normal(2 * m) / np.tile(np.arange(1, m + 1), 2)


def test_measures_known_limits():
    rng = np.random.default_rng(1)
    m, n = 100, 16
    truth = _random_state(rng, m)
    first_n = np.concatenate([truth[:n], truth[m:m + n]])
    assert error_norm_sq(truth, first_n) == 0.0
    tail = np.sum(truth[n:m] ** 2) + np.sum(truth[m + n:] ** 2)
    assert state_error_sq(truth, first_n) == pytest.approx(tail, rel=1e-14)
    # deflection error of the truth's first N modes = RMS of the tail's field on 64 points
    x = np.linspace(0.0, ST.beam.length, 64)
    tail_field = (truth[n:m] / OBS100.omega[n:]) @ OBS100.spectrum.shapes(x)[n:]
    grid = deflection_grid(OBS100.spectrum)
    assert grid.shape == (100, 64)
    assert deflection_error(truth, first_n, grid) == pytest.approx(
        np.sqrt(np.mean(tail_field ** 2)), rel=1e-12)
    # state_error_sq >= error_norm_sq, equal when the truth has no tail
    for _ in range(20):
        est = _random_state(rng, n)
        assert state_error_sq(truth, est) >= error_norm_sq(truth, est)
        short = np.concatenate([truth[:n], np.zeros(m - n), truth[m:m + n], np.zeros(m - n)])
        assert state_error_sq(short, est) == pytest.approx(error_norm_sq(short, est), rel=1e-14)
    m3 = ErrorMeasures(OBS100.spectrum)(truth, first_n)
    assert (m3.e_norm_sq, m3.deflection_error) == (0.0, deflection_error(truth, first_n, grid))


def test_state_error_sq_is_twice_the_energy_of_the_field():
    """|z|^2 = int EI w''^2 + kappa w(l0)^2 + int rho v^2 + m v(l0)^2, by quadrature."""
    m = 30
    obs = ST.system(m)
    z = paper_start(obs.omega)
    p = ST.beam
    q, v = z[:m] / obs.omega, z[m:]

    def integral(f):
        return sum(scipy.integrate.quad(f, a, b, epsabs=0, epsrel=1e-12, limit=400)[0]
                   for a, b in ((0, p.body_position), (p.body_position, p.length)))

    def field(coef, k):
        return lambda x: float(coef @ obs.spectrum.shapes([x], k)[:, 0])

    body = obs.spectrum.at_body
    energy = (p.bending_stiffness * integral(lambda x: field(q, 2)(x) ** 2)
              + p.spring_stiffness * (q @ body) ** 2
              + p.linear_density * integral(lambda x: field(v, 0)(x) ** 2)
              + p.body_mass * (v @ body) ** 2)
    assert state_error_sq(z, np.zeros(2)) == pytest.approx(energy, rel=1e-8)
