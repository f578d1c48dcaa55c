"""Spectral problem: limits, finite-element cross-check, roots, orthogonality."""

from beam_observer.config.settings import Settings
from beam_observer.core.beam import (
    BeamParameters, frequency_function, quadrature_nodes, solve_spectrum, wavenumbers)
from beam_observer.core.checks import check_system
from beam_observer.core.errors import ParameterError
from beam_observer.core.fem import fem_frequencies, fem_mode_shapes
from beam_observer.core.modal import build_system, ModalSystem
from hypothesis import given, settings, strategies as st
import numpy as np
import pytest
from scipy.optimize import brentq

DEFAULT = BeamParameters()
HALF = 1.875 / 2
BEAMS = {
    'default': DEFAULT,
    'heavy_stiff': BeamParameters(body_mass=20.0, spring_stiffness=5.0e5),
    'centre': BeamParameters(body_position=HALF, sensor_positions=(0.3, 0.7, 1.2, 1.6)),
    'light_soft_near_end': BeamParameters(length=1.2, body_position=0.15, linear_density=2.0,
                                          bending_stiffness=500.0, body_mass=0.05,
                                          spring_stiffness=3.0, sensor_positions=(0.4, 0.9),
                                          patch_starts=(0.5,), patch_ends=(0.7,)),
    'spring_only': BeamParameters(body_mass=0.0, spring_stiffness=2.0e3),
    'mass_only': BeamParameters(body_mass=1.5, spring_stiffness=0.0),
}


def fe_args(p):
    return (p.length, p.body_position, p.linear_density, p.bending_stiffness,
            p.body_mass, p.spring_stiffness)


@pytest.mark.parametrize('name', sorted(BEAMS))
def test_frequencies_match_finite_elements(name):
    """First 10 omega agree with an independent Hermite-cubic FE model to 1e-5."""
    p = BEAMS[name]
    ours = solve_spectrum(p, 10).omega
    fe = fem_frequencies(*fe_args(p), n_elements=600, n_modes=10)
    np.testing.assert_allclose(ours, fe, rtol=1e-5)


def test_no_root_missed_or_duplicated_first_40():
    """The count and values of the first 40 roots agree with a fine FE mesh (heavy body)."""
    for p in (DEFAULT, BEAMS['heavy_stiff'], BEAMS['centre']):
        ours = solve_spectrum(p, 40).omega
        fe = fem_frequencies(*fe_args(p), n_elements=900, n_modes=40)
        np.testing.assert_allclose(ours, fe, rtol=2e-4)
        assert np.all(np.diff(ours) > 0)


def test_bare_beam_limit():
    """Bare beam: m = kappa = 0 gives omega_j = (j pi / l)^2 sqrt(EI / rho) to 1e-12."""
    p = BeamParameters(body_mass=0.0, spring_stiffness=0.0)
    j = np.arange(1, 51)
    exact = (j * np.pi / p.length) ** 2 * np.sqrt(p.bending_stiffness / p.linear_density)
    np.testing.assert_allclose(solve_spectrum(p, 50).omega, exact, rtol=1e-12)


def test_vanishing_body_tends_to_bare_beam():
    """A tiny mass and spring perturb the bare frequencies by O(size) (continuity at 0)."""
    p = BeamParameters(body_mass=1e-9, spring_stiffness=1e-7)
    j = np.arange(1, 21)
    exact = (j * np.pi / p.length) ** 2 * np.sqrt(p.bending_stiffness / p.linear_density)
    np.testing.assert_allclose(solve_spectrum(p, 20).omega, exact, rtol=1e-7)


def _printed_chareq(p, mu, sign):
    """
    Evaluate the paper's printed Delta(mu) (sign=+1) or with the kappa-term sign corrected (-1).

    Divided by ``sinh(mu l) / mu^2`` to keep it bounded.
    """
    l, l0, rho, ei, m, kappa = (p.length, p.body_position, p.linear_density,
                                p.bending_stiffness, p.body_mass, p.spring_stiffness)
    ch, c = np.cosh(mu * (l - 2 * l0)), np.cos(mu * (l - 2 * l0))
    sn, sh = np.sin(mu * l), np.sinh(mu * l)
    delta = (m / (4 * mu * rho) * ((ch - np.cosh(mu * l)) * sn + (c - np.cos(mu * l)) * sh)
             - sn * sh / mu ** 2
             + kappa / (4 * ei * mu ** 5) * ((np.cosh(mu * l) - ch) * sn
                                             - (c + sign * np.cos(mu * l)) * sh))
    return delta / (sh / mu ** 2)


def test_printed_characteristic_equation_has_a_sign_error():
    """
    The printed chareq is off; with one sign corrected it is the derived condition.

    The printed kappa term has ``(cos mu(l - 2 l0) + cos mu l)``; the jump condition
    gives ``(cos mu(l - 2 l0) - cos mu l)``.  The printed equation's first root is
    15.0 rad/s where the FE model and the derived condition give 18.88 rad/s.
    """
    p = DEFAULT
    fe = fem_frequencies(*fe_args(p), n_elements=400, n_modes=6)
    grid = np.linspace(0.05, 9.0, 100001)
    first = {}
    for sign in (+1.0, -1.0):
        v = _printed_chareq(p, grid, sign)
        i = np.flatnonzero(np.sign(v[1:]) != np.sign(v[:-1]))[0]
        mu1 = brentq(lambda m: _printed_chareq(p, m, sign), grid[i], grid[i + 1])
        first[sign] = mu1 ** 2 * np.sqrt(p.bending_stiffness / p.linear_density)
    assert abs(first[-1.0] / fe[0] - 1) < 1e-8
    assert abs(first[+1.0] / fe[0] - 1) > 0.1
    # the corrected form vanishes at our roots
    mu = solve_spectrum(p, 6).mu
    assert np.all(np.abs(_printed_chareq(p, mu, -1.0)) < 1e-9)
    assert np.all(np.abs(frequency_function(p, mu)) < 1e-6)


def test_centre_body_leaves_even_modes_bare_and_checks_name_them():
    """Body at l/2: even modes keep W_j(l0) = 0 and the bare frequency; Assumption 4 names them."""
    p = BEAMS['centre']
    spec = solve_spectrum(p, 20)
    j = np.arange(1, 21)
    bare = (j * np.pi / p.length) ** 2 * np.sqrt(p.bending_stiffness / p.linear_density)
    even = j % 2 == 0
    np.testing.assert_allclose(spec.omega[even], bare[even], rtol=1e-13)
    assert np.all(np.abs(spec.at_body[even]) < 1e-12)
    assert np.all(np.abs(spec.at_body[~even]) > 1e-3)
    # only the body-displacement output
    system = build_system(p, 20)
    only_body = ModalSystem(system.omega, system.b1, system.c1[:1], 'paper',
                            system.output_names[:1], system.input_names, system.spectrum)
    report = check_system(only_body, [6.0])
    a4 = report['assumption_4']
    assert a4.level == 'error'
    assert a4.modes == tuple(range(2, 21, 2))
    assert '2, 4, 6' in a4.message
    # with the curvature sensors as well, every mode is seen
    assert check_system(system, [6.0] * 5)['assumption_4'].level == 'ok'


def test_orthogonality_500_modes():
    """|<W_i, W_j> - delta_ij| < 1e-8 for N = 500, with a quadrature unlike the normalising one."""
    for p in (DEFAULT, BEAMS['heavy_stiff'], BEAMS['spring_only']):
        spec = solve_spectrum(p, 500)
        x, w = quadrature_nodes(p, spec.mu[-1], order=23, per_half_wave=1.7)
        values = spec.shapes(x)
        gram = spec.inner_product(values, values, w, spec.at_body, spec.at_body)
        assert np.abs(gram - np.eye(500)).max() < 1e-8


def test_thousands_of_modes_without_overflow():
    """Exponential scaling: 1500 modes, finite bounded shapes and derivatives."""
    spec = solve_spectrum(DEFAULT, 1500)
    assert np.all(np.isfinite(spec.omega)) and np.all(np.diff(spec.omega) > 0)
    x = np.linspace(0, DEFAULT.length, 101)
    for k in range(4):
        vals = spec.shapes(x, derivative=k) / spec.mu[:, None] ** k
        assert np.all(np.isfinite(vals))
        assert np.abs(vals).max() < 5 * np.sqrt(2 / (DEFAULT.linear_density * DEFAULT.length))


def test_mode_shapes_match_finite_elements():
    """Energy-normalised W_j at the FE nodes equal the FE eigenvectors (first 8 modes)."""
    for p in (DEFAULT, BEAMS['heavy_stiff']):
        x, omega, w_fe = fem_mode_shapes(*fe_args(p), n_elements=600, n_modes=8)
        w = solve_spectrum(p, 8).shapes(x)
        np.testing.assert_allclose(w, w_fe, atol=1e-5 * np.abs(w_fe).max())


def test_derivatives_match_finite_differences():
    """W', W'', W''' agree with central differences of W away from l0."""
    spec = solve_spectrum(DEFAULT, 12)
    x = np.array([0.1, 0.5, 1.0, 1.3, 1.5, 1.8])
    h = 1e-4
    for k in range(1, 4):
        fd = (spec.shapes(x + h, k - 1) - spec.shapes(x - h, k - 1)) / (2 * h)
        np.testing.assert_allclose(spec.shapes(x, k), fd, rtol=1e-5,
                                   atol=1e-6 * np.abs(fd).max())


def test_jump_condition_and_boundary_conditions_hold():
    """Each W_j satisfies W = W'' = 0 at the ends and the shear jump at l0."""
    p = DEFAULT
    spec = solve_spectrum(p, 30)
    ends = np.array([0.0, p.length])
    assert np.abs(spec.shapes(ends, 0)).max() < 1e-12
    assert np.abs(spec.shapes(ends, 2) / spec.mu[:, None] ** 2).max() < 1e-12
    eps = 1e-9
    left = spec.shapes([p.body_position - eps], 3)[:, 0]
    right = spec.shapes([p.body_position + eps], 3)[:, 0]
    rhs = (p.spring_stiffness - spec.omega ** 2 * p.body_mass) * spec.at_body / p.bending_stiffness
    assert np.all(np.abs(left - right - rhs) <= 1e-6 * np.abs(rhs) + 1e-9 * spec.mu ** 3)


beams = st.builds(
    lambda length, frac, rho, ei, m, kappa: BeamParameters(
        length=length, body_position=frac * length, linear_density=rho, bending_stiffness=ei,
        body_mass=m, spring_stiffness=kappa, sensor_positions=(),
        patch_starts=(), patch_ends=()),
    st.floats(0.5, 3.0), st.floats(0.05, 0.95), st.floats(0.1, 5.0), st.floats(1.0, 1e3),
    st.one_of(st.just(0.0), st.floats(1e-3, 50.0)),
    st.one_of(st.just(0.0), st.floats(1e-2, 1e6)))


@settings(max_examples=25)
@given(beams)
def test_random_beams_match_finite_elements_and_interlace(p):
    """Random beams: FE agreement, strict increase, and one root between consecutive poles."""
    mu, node, _ = wavenumbers(p, 12)
    fe = fem_frequencies(*fe_args(p), n_elements=400, n_modes=12)
    omega = mu ** 2 * np.sqrt(p.bending_stiffness / p.linear_density)
    np.testing.assert_allclose(omega, fe, rtol=1e-4)
    assert np.all(np.diff(mu) > 0)
    # interlacing with the bare wavenumbers: at most one loaded root in each (mu_n, mu_{n+1}]
    # apart from the body's own pole, so the counts below each bare pole differ by <= 1
    bare = np.arange(1, 14) * np.pi / p.length
    count = np.searchsorted(mu, bare, side='right')
    assert np.all(np.abs(count - np.arange(1, 14)) <= 1)


def test_invalid_beams_are_rejected_with_the_field_name_and_the_settings_with_the_key():
    """The model names its own field; the settings layer the key the user set (issue 11.4)."""
    for fields, name in [({'body_position': 2.0}, 'body_position'),
                         ({'sensor_positions': (0.1, 1.9)}, 'sensor_positions'),
                         ({'sensor_positions': (0.1, 1.378)}, 'sensor_positions'),
                         ({'patch_starts': (1.3,), 'patch_ends': (1.4,)},
                          'patch_starts/patch_ends'),
                         ({'linear_density': -1.0}, 'linear_density')]:
        with pytest.raises(ParameterError) as err:
            BeamParameters(**fields)
        assert err.value.name == name and str(err.value).startswith(f'{name} = ')
        values = {f'beam.{k}': list(v) if isinstance(v, tuple) else v for k, v in fields.items()}
        with pytest.raises(ParameterError) as err:
            Settings(values)
        assert err.value.name == f'beam.{name}', err.value
        with pytest.raises(ParameterError) as err:
            Settings({f'plant.{k}': v for k, v in values.items()}).plant_beam()
        assert err.value.name == f'plant.beam.{name}', err.value
    with pytest.raises(ParameterError) as err:
        solve_spectrum(DEFAULT, 0)
    assert err.value.name == 'n_modes'


@pytest.mark.parametrize('m, kappa, frac', [(3.2e-240, 0.0, 0.5), (3.9e-271, 1.0, 0.75),
                                            (1e-12, 1e9, 0.3), (0.0, 2.2e-313, 0.5),
                                            (0.5, 1e-300, 0.4)])
def test_extreme_bodies_do_not_break_the_bracketing(m, kappa, frac):
    """Regressions found by hypothesis: denormal masses put the body pole far away."""
    p = BeamParameters(length=1.0, body_position=frac, linear_density=1.0,
                       bending_stiffness=5.0, body_mass=m, spring_stiffness=kappa,
                       sensor_positions=(0.13,), patch_starts=(), patch_ends=())
    omega = solve_spectrum(p, 8).omega
    fe = fem_frequencies(*fe_args(p), n_elements=400, n_modes=8)
    np.testing.assert_allclose(omega, fe, rtol=1e-5)


def test_body_resonance_equal_to_a_bare_frequency():
    """Body resonance kappa / m = bare omega_3^2: poles merge, the bare mode stays a mode."""
    bare3 = (3 * np.pi / DEFAULT.length) ** 2 * np.sqrt(
        DEFAULT.bending_stiffness / DEFAULT.linear_density)
    p = BeamParameters(body_mass=0.5, spring_stiffness=0.5 * bare3 ** 2)
    omega = solve_spectrum(p, 10).omega
    fe = fem_frequencies(*fe_args(p), n_elements=600, n_modes=10)
    np.testing.assert_allclose(omega, fe, rtol=1e-5)
    assert np.min(np.abs(omega / bare3 - 1)) < 1e-12
