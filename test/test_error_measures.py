"""The three error measures on blocks (`core.projection.error_blocks`) against independent sums."""

from beam_observer.config.settings import Settings
from beam_observer.core.projection import (
    deflection_error, deflection_grid, error_blocks, error_norm_sq, ErrorMeasures,
    state_error_sq)
import mpmath
import numpy as np
import pytest

N, M = 16, 40


@pytest.fixture(scope='module')
def spectrum():
    return Settings({'modes': N}).system(M).spectrum


def _block(spectrum, rows, converged=False):
    """Truths of `M` modes at the paper's scale and estimates of `N` near them (or not)."""
    rng = np.random.default_rng(7)
    scale = np.concatenate([1.0 / (np.arange(1, M + 1) * spectrum.omega)] * 2)
    z = rng.standard_normal((rows, 2 * M)) * scale
    zb = np.concatenate([z[:, :N], z[:, M:M + N]], axis=1)
    # converged: errors 1e-9 of the truth (a difference of nearly equal fields)
    zb = zb * (1.0 + (1e-9 if converged else 0.3) * rng.standard_normal(zb.shape))
    return z, zb


def _exact(z, zb, grid):
    """Return the three measures in 40-digit arithmetic, term by term (no numpy reduction)."""
    with mpmath.workdps(40):
        zi, zbi = [mpmath.mpf(float(v)) for v in z], [mpmath.mpf(float(v)) for v in zb]
        e2 = sum((zi[j] - zbi[j]) ** 2 + (zi[M + j] - zbi[N + j]) ** 2 for j in range(N))
        s2 = e2 + sum(zi[j] ** 2 + zi[M + j] ** 2 for j in range(N, M))
        p = grid.shape[1]
        w = [sum(zi[j] * mpmath.mpf(float(grid[j, i])) for j in range(M))
             - sum(zbi[j] * mpmath.mpf(float(grid[j, i])) for j in range(N)) for i in range(p)]
        dw = mpmath.sqrt(sum(v ** 2 for v in w) / p)
        return float(e2), float(s2), float(dw)


@pytest.mark.parametrize('converged', [False, True])
def test_blocks_equal_the_per_sample_values_and_exact_sums(spectrum, converged):
    """A block of 500 gives each row's per-sample value and the 40-digit sum, to 1e-12."""
    z, zb = _block(spectrum, 500, converged)
    em = ErrorMeasures(spectrum)
    grid = deflection_grid(spectrum)
    e2, s2, dw = em.block(z, zb)
    assert e2.shape == s2.shape == dw.shape == (500,)
    halves = error_blocks((z[:, :M], z[:, M:]), zb, grid)      # the halves apart: the same
    assert all(np.array_equal(a, b) for a, b in zip((e2, s2, dw), halves))
    for i in range(0, 500, 7):
        one = em(z[i], zb[i])
        got = (one.e_norm_sq, one.state_error_sq, one.deflection_error)
        assert got == (error_norm_sq(z[i], zb[i]), state_error_sq(z[i], zb[i]),
                       deflection_error(z[i], zb[i], grid))
        np.testing.assert_allclose((e2[i], s2[i], dw[i]), got, rtol=1e-12, atol=0)
    for i in (0, 123, 499):
        np.testing.assert_allclose((e2[i], s2[i], dw[i]), _exact(z[i], zb[i], grid),
                                   rtol=1e-12, atol=0)
    assert np.all(s2 > e2) and np.all(dw > 0)


def test_a_truth_of_the_estimates_modes_has_no_tail(spectrum):
    """``M = N``: state_error_sq is ||e_N||^2 (exactly), and the deflection is the exact one."""
    z, zb = _block(spectrum, 20)
    z = np.concatenate([z[:, :N], z[:, M:M + N]], axis=1)
    grid = deflection_grid(spectrum)[:N]
    e2, s2, dw = error_blocks(z, zb, grid)
    assert np.array_equal(e2, s2)
    with mpmath.workdps(40):
        p = grid.shape[1]
        exact = [float(mpmath.sqrt(sum(sum((mpmath.mpf(float(z[r, j])) - float(zb[r, j]))
                                           * float(grid[j, i]) for j in range(N)) ** 2
                                       for i in range(p)) / p)) for r in range(3)]
    np.testing.assert_allclose(dw[:3], exact, rtol=1e-12, atol=0)
    assert error_blocks(z, zb)[2] is None
