"""
Tests of the finite-element beam (`beam_observer.core.fem`) against closed forms only.

Closed forms used (derivations sketched here):

* bare pinned-pinned beam: ``omega_j = (j pi / l)**2 sqrt(EI / rho)``,
  ``W_j = sqrt(2 / (rho l)) sin(j pi x / l)``;
* point receptance of the bare beam (``beta**4 = rho omega**2 / EI``, ``b = l - a``)::

      G(x, a) = [sin(b x<) sin(b (l - x>)) / sin(b l)
                 - sinh(b x<) sinh(b (l - x>)) / sinh(b l)] / (2 EI b**3),   b = beta

  from ``EI (D^4 - beta^4) = EI (D^2 - beta^2)(D^2 + beta^2)``, partial fractions and the
  Dirichlet Green's functions of ``D^2 -/+ beta^2`` (pinned ends give ``W = W'' = 0``).
  A body ``m`` and spring ``kappa`` at ``a`` push with ``-(kappa - m omega^2) W(a)``, so
  the frequency equation is ``1 + (kappa - m omega**2) G(a, a) = 0`` (or ``W(a) = 0``),
  and the mode shape is ``W(x) ~ G(x, a)``;
* ``l0 = l / 2``: modes antisymmetric about the centre have ``W(l/2) = 0`` and do not see
  the body; with a rigid support the symmetric modes are pinned-clamped half spans,
  ``tan(beta l / 2) = tanh(beta l / 2)``;
* bounds on ``omega_1``: Rayleigh with the static shape gives ``omega_1**2 < k / m``;
  Dunkerley (``1 / omega_1**2 <= tr(K^-1 M)``) gives
  ``1 / omega_1**2 <= rho l**4 / (90 EI) + m / k``, with ``k = kappa + 3 EI l / (a b)**2``.
"""

from beam_observer.core.fem import fem_frequencies, fem_mode_shapes
import numpy as np
import pytest
import scipy.integrate
import scipy.optimize

BEAM = {'length': 1.875, 'body_position': 1.378, 'linear_density': 0.675,
        'bending_stiffness': 36.46}
CASES = [
    dict(BEAM, body_mass=0.5, spring_stiffness=100.0),
    dict(BEAM, body_mass=3.0, spring_stiffness=0.0),
    dict(BEAM, body_mass=0.0, spring_stiffness=5.0e3),
    {'length': 2.0, 'body_position': 0.3, 'linear_density': 1.3, 'bending_stiffness': 10.0,
     'body_mass': 0.7, 'spring_stiffness': 40.0},
]


def _bare(length, linear_density, bending_stiffness, n_modes, **_):
    j = np.arange(1, n_modes + 1)
    return (j * np.pi / length) ** 2 * np.sqrt(bending_stiffness / linear_density)


def _sinh_ratio(beta, p, q, length):
    """Return ``sinh(beta p) sinh(beta q) / sinh(beta l)`` without overflow (``p+q <= l``)."""
    return (np.exp(beta * (p + q - length)) * np.expm1(-2 * beta * p) * np.expm1(-2 * beta * q)
            / (-2.0 * np.expm1(-2 * beta * length)))


def _receptance(x, a, omega, length, linear_density, bending_stiffness):
    """Closed-form ``G(x, a; omega)`` of the bare pinned-pinned beam (see module doc)."""
    beta = (linear_density * omega ** 2 / bending_stiffness) ** 0.25
    p, q = np.minimum(x, a), length - np.maximum(x, a)
    trig = np.sin(beta * p) * np.sin(beta * q) / np.sin(beta * length)
    return (trig - _sinh_ratio(beta, p, q, length)) / (2 * bending_stiffness * beta ** 3)


def _exact(length, body_position, linear_density, bending_stiffness, body_mass,
           spring_stiffness, n_modes):
    """Roots of ``2 EI beta^3 sin(beta l) (1 + (kappa - m omega^2) G(a, a)) = 0``."""
    a, b = body_position, length - body_position

    def char(beta):
        omega2 = bending_stiffness * beta ** 4 / linear_density
        bracket = (np.sin(beta * a) * np.sin(beta * b)
                   - np.sin(beta * length) * _sinh_ratio(beta, a, b, length))
        return (2 * bending_stiffness * beta ** 3 * np.sin(beta * length)
                + (spring_stiffness - body_mass * omega2) * bracket)

    grid = np.linspace(1e-3, (n_modes + 1.5) * np.pi, 400 * (n_modes + 2)) / length
    vals = char(grid)
    idx = np.flatnonzero(np.sign(vals[:-1]) * np.sign(vals[1:]) < 0)[:n_modes]
    betas = np.array([scipy.optimize.brentq(char, grid[i], grid[i + 1], xtol=1e-15,
                                            rtol=1e-15) for i in idx])
    assert betas.size == n_modes
    return betas ** 2 * np.sqrt(bending_stiffness / linear_density)


def test_bare_beam_frequencies():
    for position in (BEAM['body_position'], 0.5 * BEAM['length']):
        args = dict(BEAM, body_position=position, body_mass=0.0, spring_stiffness=0.0)
        omega = fem_frequencies(**args, n_elements=200, n_modes=10)
        np.testing.assert_allclose(omega, _bare(**BEAM, n_modes=10), rtol=1e-6, atol=0)


@pytest.mark.parametrize('mass, spring', [(0.0, 0.0), (0.5, 100.0)])
def test_convergence_order_is_four(mass, spring):
    # l0 = 3 l / 4 so that 20 -> 40 elements halves h exactly (15 + 5 -> 30 + 10).
    args = dict(BEAM, body_position=0.75 * BEAM['length'], body_mass=mass,
                spring_stiffness=spring)
    exact = _exact(**args, n_modes=5)
    err = [fem_frequencies(**args, n_elements=n, n_modes=5) / exact - 1 for n in (20, 40)]
    assert np.all(err[0] > 0) and np.all(err[1] > 0)  # conforming FEM: upper bounds
    order = np.log2(err[0] / err[1])
    assert np.all(np.abs(order - 4.0) < 0.2), order


def test_receptance_matches_modal_series():
    length, rho, ei, a = 1.875, 0.675, 36.46, 1.378
    n = np.arange(1, 20001)
    omega_n = (n * np.pi / length) ** 2 * np.sqrt(ei / rho)
    for x in (0.4, a, 1.7):
        for omega in (3.0, 25.0, 140.0):
            series = np.sum(2 / (rho * length) * np.sin(n * np.pi * x / length)
                            * np.sin(n * np.pi * a / length) / (omega_n ** 2 - omega ** 2))
            closed = _receptance(x, a, omega, length, rho, ei)
            assert closed == pytest.approx(series, rel=1e-9)


@pytest.mark.parametrize('case', CASES)
def test_frequencies_match_characteristic_equation(case):
    exact = _exact(**case, n_modes=10)
    np.testing.assert_allclose(fem_frequencies(**case, n_elements=200, n_modes=10), exact,
                               rtol=1e-6, atol=0)


def test_fine_mesh_matches_characteristic_equation():
    exact = _exact(**CASES[0], n_modes=6)
    np.testing.assert_allclose(fem_frequencies(**CASES[0], n_elements=400, n_modes=6),
                               exact, rtol=1e-8, atol=0)


@pytest.mark.parametrize('mass, spring', [(0.5, 100.0), (5.0, 0.0), (0.0, 1e4), (2.0, 1e5)])
def test_antisymmetric_modes_ignore_central_body(mass, spring):
    args = dict(BEAM, body_position=0.5 * BEAM['length'], body_mass=mass,
                spring_stiffness=spring)
    omega = fem_frequencies(**args, n_elements=200, n_modes=12)
    bare_fem = fem_frequencies(**dict(args, body_mass=0.0, spring_stiffness=0.0),
                               n_elements=200, n_modes=8)
    for target, target_fem in zip(_bare(**BEAM, n_modes=8)[1::2], bare_fem[1::2]):
        assert np.min(np.abs(omega / target - 1)) < 1e-6
        assert np.min(np.abs(omega / target_fem - 1)) < 1e-10  # same (symmetric) mesh


def test_rigid_central_support():
    ei, rho, length = BEAM['bending_stiffness'], BEAM['linear_density'], BEAM['length']
    args = dict(BEAM, body_position=0.5 * length, body_mass=0.0,
                spring_stiffness=1e12 * ei / length ** 3)
    omega = fem_frequencies(**args, n_elements=200, n_modes=8)
    roots = [scipy.optimize.brentq(lambda z: np.sin(z) * np.cosh(z) - np.cos(z) * np.sinh(z),
                                   (k + 0.1) * np.pi, (k + 0.49) * np.pi) for k in (1, 2, 3, 4)]
    symmetric = (2 * np.array(roots) / length) ** 2 * np.sqrt(ei / rho)
    expected = np.sort(np.concatenate([symmetric, _bare(**BEAM, n_modes=8)[1::2]]))
    np.testing.assert_allclose(omega, expected, rtol=1e-6, atol=0)


@pytest.mark.parametrize('mass, spring', [(0.5, 100.0), (50.0, 0.0), (1e3, 1e4), (0.1, 0.0)])
def test_fundamental_bounds(mass, spring):
    case = dict(BEAM, body_mass=mass, spring_stiffness=spring)
    a, l, ei = case['body_position'], case['length'], case['bending_stiffness']
    k_static = spring + 3 * ei * l / (a * (l - a)) ** 2
    lower = 1 / np.sqrt(case['linear_density'] * l ** 4 / (90 * ei) + mass / k_static)
    omega_1 = fem_frequencies(**case, n_elements=100, n_modes=1)[0]
    assert lower <= omega_1 < np.sqrt(k_static / mass)
    if mass >= 50.0:  # heavy body: both bounds close in at O(rho l / m)
        assert np.sqrt(k_static / mass) / lower - 1 < 0.02


def test_bare_mode_shapes():
    args = dict(BEAM, body_mass=0.0, spring_stiffness=0.0)
    x, omega, shapes = fem_mode_shapes(**args, n_elements=200, n_modes=8)
    np.testing.assert_allclose(omega, _bare(**BEAM, n_modes=8), rtol=1e-6)
    j = np.arange(1, 9)[:, None]
    exact = np.sqrt(2 / (BEAM['linear_density'] * BEAM['length'])) * np.sin(
        j * np.pi * x[None, :] / BEAM['length'])
    np.testing.assert_allclose(shapes, exact, rtol=0, atol=1e-6)


@pytest.mark.parametrize('case', CASES)
def test_mode_shapes_match_receptance(case):
    n_modes = 6
    x, omega, shapes = fem_mode_shapes(**case, n_elements=200, n_modes=n_modes)
    exact_omega = _exact(**case, n_modes=n_modes)
    np.testing.assert_allclose(omega, exact_omega, rtol=1e-7)
    a, l, rho, m = (case[k] for k in ('body_position', 'length', 'linear_density', 'body_mass'))
    beam = (l, rho, case['bending_stiffness'])
    fine = np.linspace(0.0, l, 20001)
    for j, om in enumerate(exact_omega):
        norm2 = (rho * scipy.integrate.quad(lambda s: _receptance(s, a, om, *beam) ** 2, 0, l,
                                            points=[a], epsabs=0, epsrel=1e-13, limit=200)[0]
                 + m * _receptance(a, a, om, *beam) ** 2)
        exact = _receptance(x, a, om, *beam) / np.sqrt(norm2)
        exact *= np.sign(_receptance(fine[1], a, om, *beam))  # slope at x = 0 positive
        np.testing.assert_allclose(shapes[j], exact, rtol=0, atol=1e-6 * np.abs(exact).max())
    # M-orthonormality, from the nodal values (Simpson on each uniform sub-mesh).
    i0 = int(np.flatnonzero(x == a)[0])
    gram = m * np.outer(shapes[:, i0], shapes[:, i0])
    for sl in (slice(0, i0 + 1), slice(i0, None)):
        prod = shapes[:, None, sl] * shapes[None, :, sl]
        gram += rho * scipy.integrate.simpson(prod, x=x[sl], axis=-1)
    np.testing.assert_allclose(gram, np.eye(n_modes), rtol=0, atol=1e-6)
