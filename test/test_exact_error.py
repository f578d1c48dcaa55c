"""
The closed-form exact error against an independent extended-precision reference.

The reference forms ``A - F C`` in 30-digit mpmath arithmetic from the model
data (``omega``, ``C1``, ``gamma`` taken as exact) and evaluates ``V
exp(Lambda t) V^-1 e(0)`` from mpmath's own eigendecomposition: no secular
equation, no Newton, no double-precision rounding.
"""

from beam_observer.core.beam import BeamParameters
from beam_observer.core.errors import ParameterError
from beam_observer.core.modal import build_system
from beam_observer.core.zoh import held_input_matrix, van_loan, ZohFlow
from beam_observer.studies.analysis import error_modes, exact_error, paper_initial_error
import mpmath
import numpy as np
import pytest

DEFAULT = BeamParameters()
DT = 1e-3
# Vectors are compared up to t = 3 s: beyond, the phase omega t of a mode
# rounded to double (an error of about eps omega t) dominates any method.
VECTOR_TIMES = (0.001, 0.1, 1.0, 3.0)
NORM_TIMES = (0.1, 1.0, 10.0, 60.0)


def _generator(system, gains):
    """
    Return ``A - F C`` in mpmath from ``omega``, ``C1``, ``gamma`` (call inside ``workdps``).

    The blocks ``[[-C1^T Gamma C1, Omega], [-Omega, 0]]`` (equations ``linsys``
    and ``obsmatr``), formed by mpmath products of the exact double values.
    """
    n = system.n_modes
    omega = mpmath.diag([mpmath.mpf(float(w)) for w in system.omega])
    c1 = mpmath.matrix(system.c1.tolist())
    gamma = mpmath.diag([mpmath.mpf(float(g)) for g in gains])
    m = mpmath.zeros(2 * n, 2 * n)
    m[0:n, 0:n] = -(c1.T * gamma * c1)
    m[0:n, n:2 * n] = omega
    m[n:2 * n, 0:n] = -omega
    return m


def _reference(system, gains, e0, times, dps=30):
    n = system.n_modes
    with mpmath.workdps(dps):
        m = _generator(system, gains)
        values, vectors = mpmath.eig(m)
        coef = mpmath.lu_solve(vectors, mpmath.matrix([float(v) for v in e0]))
        out = []
        for t in times:
            e = vectors * mpmath.matrix([coef[k] * mpmath.exp(values[k] * mpmath.mpf(t))
                                         for k in range(2 * n)])
            out.append([mpmath.re(v) for v in e])
            assert max(abs(mpmath.im(v)) for v in e) < mpmath.mpf(10) ** (6 - dps)
        return out


@pytest.fixture(scope='module')
def sys16():
    return build_system(DEFAULT, 16)


CASES = [(6, 'paper', [6.0] * 5), (6, 'physical', [0.5, 6.0, 2.0, 12.0, 1.0]),
         (16, 'paper', [6.0] * 5)]


@pytest.mark.parametrize('n_modes, output_model, gains', CASES)
def test_exact_error_matches_a_30_digit_reference(sys16, n_modes, output_model, gains):
    """Relative error below 1e-12: of e(t) up to 3 s, of ||e(t)||^2 up to 60 s."""
    system = (sys16.truncated(n_modes) if output_model == 'paper'
              else build_system(DEFAULT, n_modes, output_model))
    e0 = paper_initial_error(system)
    times = sorted(set(VECTOR_TIMES + NORM_TIMES))
    ref = dict(zip(times, _reference(system, gains, e0, times)))
    info = {}
    e = exact_error(system, gains, e0, DT, int(round(times[-1] / DT)), info=info)
    assert info['method'] == 'modal', info
    for t in times:
        got = e[int(round(t / DT))]
        want = np.array([float(v) for v in ref[t]])
        with mpmath.workdps(30):
            norm_ref = float(mpmath.fsum(v * v for v in ref[t]))
        assert abs(got @ got - norm_ref) <= 1e-12 * norm_ref, t
        if t in VECTOR_TIMES:
            assert np.linalg.norm(got - want) <= 1e-12 * np.linalg.norm(want), t


def test_modal_agrees_with_expm_stepping_within_its_accuracy(sys16):
    """The old method (expm once, then products) agrees to its own error, ~1e-9 here."""
    gains = [6.0] * 5
    e0 = paper_initial_error(sys16)
    modal = exact_error(sys16, gains, e0, DT, 3000, method='modal')
    stepped = exact_error(sys16, gains, e0, DT, 3000, method='expm')
    err = np.linalg.norm(modal - stepped, axis=1) / np.linalg.norm(modal, axis=1)
    assert err.max() < 1e-8
    assert np.array_equal(exact_error(sys16, gains, e0, DT, 3000), modal)


def test_theorem_1_holds_for_the_modal_solution_at_n_40():
    """||e(t)||^2 never increases on the paper's experiment (N = 40, 60 s at 1 ms)."""
    system = build_system(DEFAULT, 40)
    info = {}
    e = exact_error(system, [6.0] * 5, paper_initial_error(system), DT, 60000, info=info)
    assert info['method'] == 'modal' and info['condition'] < 2.0
    norm = np.sum(e ** 2, axis=1)
    assert np.all(np.diff(norm) <= 1e-13 * norm[:-1])


def test_ill_conditioned_modes_fall_back_to_expm():
    """Critical damping of one mode (a double real eigenvalue): expm stepping, reported."""
    system = build_system(DEFAULT, 1)
    w, k = system.omega[0], np.sum(system.c1[:, 0] ** 2)
    gains = [2 * w / k] * 5
    modes = error_modes(system, gains)
    assert not modes.usable and modes.reason
    e0 = paper_initial_error(system)
    info = {}
    e = exact_error(system, gains, e0, DT, 200, info=info)
    assert info['method'] == 'expm' and info['reason'] == modes.reason
    # Critically damped: xi = (1 - w t) e^{-w t} xi0 + w t e^{-w t} eta0 (Delta = delta).
    t = np.arange(201) * DT
    xi = ((1 - w * t) + w * t) * np.exp(-w * t) * e0[0]
    np.testing.assert_allclose(e[:, 0], xi, rtol=1e-9)
    with pytest.raises(ParameterError, match='method'):
        exact_error(system, gains, e0, DT, 200, method='modal')
    with pytest.raises(ParameterError, match='method'):
        exact_error(system, gains, e0, DT, 200, method='eig')


@pytest.mark.parametrize('method', ['modal', 'expm'])
def test_progress_is_reported_about_twenty_times(sys16, method):
    """The blocked modal evaluation reports progress as often as the stepping does."""
    got = []
    exact_error(sys16, [6.0] * 5, paper_initial_error(sys16), DT, 5000, got.append, method)
    assert 19 <= len(got) <= 21 and got[-1] == 1.0 and np.all(np.diff(got) > 0)


@pytest.mark.parametrize('n_modes', [6, 16])
def test_zoh_step_matches_a_30_digit_reference(n_modes):
    """
    One zoh step of any length (9.6) against ``V exp(Lambda tau) V^-1`` in mpmath.

    The held-input term is ``V diag(expm1(lambda tau) / lambda) V^-1 [B, F] (u,
    y)``.  Measured: the eigendecomposition step is within 2e-15 at N = 6 and
    16; ``expm`` of the Van Loan block within 2e-14 (N = 6) and 3e-12 (N =
    16) for tau = 1e-4 .. 1e-2 s, its error growing with ``||(A - F C) tau||``.
    """
    system = build_system(DEFAULT, n_modes)
    gamma = np.full(system.n_outputs, 6.0)
    flow = ZohFlow(system, gamma)
    rng = np.random.default_rng(n_modes)
    z = rng.standard_normal(2 * n_modes)
    y, u = rng.standard_normal(system.n_outputs), rng.standard_normal(system.n_inputs)
    with mpmath.workdps(30):
        values, vectors = mpmath.eig(_generator(system, gamma))
        held = mpmath.matrix((held_input_matrix(system, gamma) @ np.concatenate([u, y])).tolist())
        cz = mpmath.lu_solve(vectors, mpmath.matrix(z.tolist()))
        ch = mpmath.lu_solve(vectors, held)
        for tau in (1e-4, 1e-3, 1.02e-3, 1e-2):
            t = mpmath.mpf(tau)
            coef = mpmath.matrix([mpmath.exp(lam * t) * cz[k] + mpmath.expm1(lam * t) / lam * ch[k]
                                  for k, lam in enumerate(values)])
            ref = np.array([float(mpmath.re(v)) for v in vectors * coef])
            scale = np.linalg.norm(ref)
            assert np.linalg.norm(flow.advance(z, y, u, tau) - ref) <= 5e-15 * scale, tau
            phi, gam_u, gam_y = van_loan(system, gamma, tau)
            expm_step = phi @ z + gam_u @ u + gam_y @ y
            assert np.linalg.norm(expm_step - ref) <= 1e-11 * scale, tau
