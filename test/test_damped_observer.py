"""
The observer's model with modal damping (``beam.damping_ratio``, issue 21).

The damped flow is checked against an independent matrix exponential of the
damped ``A_d`` (scipy), the observer's Lyapunov property against the
symmetric part of ``A_d - F C``, and the point of the parameter on a damped
modal plant: the model that knows the damping has no floor, the lossless one
has.
"""

from beam_observer.config.settings import load_parameter_file, Settings
from beam_observer.core.errors import ParameterError
from beam_observer.core.estimator import make_observer
from beam_observer.core.flow import DampedFlow, ModalFlow
from beam_observer.core.kalman import discrete_model
from beam_observer.core.observer import injection_matrix, Observer
from beam_observer.core.observers import build_observer
from beam_observer.core.plant import input_vector, InputSignal, ModalPlant
from beam_observer.core.zoh import error_generator, van_loan, ZohFlow
import numpy as np
import pytest
from scipy.linalg import expm

CONFIG = load_parameter_file('config/beam.yaml')
N, DT, ZETA = 16, 1e-3, 0.002


def settings(**values):
    return Settings({**CONFIG, 'modes': N, 'plant.modes': N, **values})


SYSTEM = settings().system()


def damped_a(system, zeta):
    """Dense ``A_d`` built directly from its definition (not from the package's flow)."""
    n = system.n_modes
    a = np.zeros((2 * n, 2 * n))
    a[:n, n:] = np.diag(system.omega)
    a[n:, :n] = -np.diag(system.omega)
    a[n:, n:] = -np.diag(2 * zeta * system.omega)
    return a


def van_loan_reference(a, b, tau):
    """``exp(A tau)`` and ``int_0^tau exp(A s) ds B`` from one scipy ``expm``."""
    n2, k = a.shape[0], b.shape[1]
    big = np.zeros((n2 + k, n2 + k))
    big[:n2, :n2], big[:n2, n2:] = a, b
    e = expm(big * tau)
    return e[:n2, :n2], e[:n2, n2:]


@pytest.mark.parametrize('tau', [1e-3, 3.7e-3])
def test_damped_flow_is_the_exact_flow_of_a_d(tau):
    a = damped_a(SYSTEM, ZETA)
    phi_ref, g_ref = van_loan_reference(a, SYSTEM.b_matrix(), tau)
    flow = DampedFlow(SYSTEM.omega, SYSTEM.b1, tau, ZETA)
    phi, g = flow.matrix()
    assert np.max(np.abs(phi - phi_ref)) < 1e-13
    assert np.max(np.abs(g - g_ref)) < 1e-12 * np.max(np.abs(g_ref))
    # the complex form (observer) is the real form (plant), up to rounding
    rng = np.random.default_rng(1)
    xi, eta, u = rng.standard_normal(N), rng.standard_normal(N), rng.standard_normal(3)
    w = xi + 1j * eta
    flow.advance(w, u)
    z_ref = phi_ref @ np.r_[xi, eta] + g_ref @ u
    flow.apply(xi, eta, u)
    assert np.max(np.abs(np.r_[w.real, w.imag] - z_ref)) < 1e-12
    assert np.max(np.abs(np.r_[xi, eta] - z_ref)) < 1e-12
    # the fused step: R K d for a gain on xi (Luenberger) and on (xi, eta) (Kalman)
    k = rng.standard_normal((N, 5)) + 1j * rng.standard_normal((N, 5))
    d = rng.standard_normal(5)
    m = flow.step_matrix(k)
    dz = m @ np.r_[d, u]
    want = phi_ref @ np.r_[k.real @ d, k.imag @ d] + g_ref @ u
    got = np.empty(2 * N)
    got[:N], got[N:] = dz[0::2], dz[1::2]
    assert np.max(np.abs(got - want)) < 1e-12


def test_zero_damping_keeps_the_lossless_code_path():
    for method in ('sampled', 'zoh', 'kalman'):
        obs = build_observer(SYSTEM, method, DT, [6.0] * 5, 1e-3, 0.1, damping_ratio=0.0)
        assert type(obs.flow) is ModalFlow and obs.flow.conj is None
    st = settings()
    assert st['beam.damping_ratio'] == 0.0
    assert type(make_observer(SYSTEM, st).flow) is ModalFlow
    assert isinstance(make_observer(SYSTEM, settings(**{'beam.damping_ratio': ZETA})).flow,
                      DampedFlow)
    # the Kalman model at zeta = 0 is the rotation it always was
    phi, g = discrete_model(SYSTEM, DT)
    phi_ref, g_ref = van_loan_reference(SYSTEM.a_matrix(), SYSTEM.b_matrix(), DT)
    assert np.max(np.abs(phi - phi_ref)) < 1e-13 and np.allclose(g, g_ref[:, 0], rtol=1e-10)


def test_damped_error_dynamics_stay_dissipative():
    gamma = np.full(5, 6.0)
    # continuous: d/dt |e|^2 = e^T (M + M^T) e <= 0 with M = A_d - F C
    m = error_generator(SYSTEM, gamma, ZETA)
    sym = np.zeros((2 * N, 2 * N))         # -2 C1^T Gamma C1 and -4 zeta Omega: NSD
    sym[:N, :N] = -2 * SYSTEM.c1.T @ np.diag(gamma) @ SYSTEM.c1
    sym[N:, N:] = -4 * ZETA * np.diag(SYSTEM.omega)
    assert np.max(np.abs(m + m.T - sym)) <= 1e-12 * np.max(np.abs(sym))
    assert np.max(np.linalg.eigvalsh(sym)) <= 1e-15 * np.max(np.abs(sym))
    assert np.allclose(m, damped_a(SYSTEM, ZETA) - SYSTEM.gain_matrix(gamma)
                       @ SYSTEM.c_matrix())
    # sampled: e <- exp(A_d h) (I + h C^T Gamma C)^-1 e is a contraction
    phi, _ = DampedFlow(SYSTEM.omega, SYSTEM.b1, DT, ZETA).matrix()
    p = np.eye(2 * N)
    p[:N, :N] -= injection_matrix(SYSTEM.c1, gamma, DT) @ SYSTEM.c1
    assert np.linalg.norm(phi @ p, 2) <= 1 + 1e-12
    # the observer itself: |e|^2 never grows on noise-free data from a damped plant
    e = run(ZETA, ZETA, 'sampled', 3000)
    assert np.all(np.diff(e) <= 1e-15 * e[0])


def test_zoh_step_of_the_damped_model():
    gamma = np.full(5, 6.0)
    flow = ZohFlow(SYSTEM, gamma, ZETA)
    assert flow.modal, flow.reason
    big = np.zeros((2 * N + 8, 2 * N + 8))
    big[:2 * N, :2 * N] = damped_a(SYSTEM, ZETA) - SYSTEM.gain_matrix(gamma) @ SYSTEM.c_matrix()
    big[:2 * N, 2 * N:2 * N + 3] = SYSTEM.b_matrix()
    big[:2 * N, 2 * N + 3:] = SYSTEM.gain_matrix(gamma)
    rng = np.random.default_rng(2)
    for tau in (1e-3, 2.3e-3):
        e = expm(big * tau)
        phi, gu, gy = flow.matrices(tau)
        assert np.max(np.abs(phi - e[:2 * N, :2 * N])) < 1e-11
        assert np.max(np.abs(gy - e[:2 * N, 2 * N + 3:])) < 1e-11
        z, y, u = rng.standard_normal(2 * N), rng.standard_normal(5), rng.standard_normal(3)
        want = e[:2 * N, :2 * N] @ z + e[:2 * N, 2 * N:2 * N + 3] @ u \
            + e[:2 * N, 2 * N + 3:] @ y
        assert np.max(np.abs(flow.advance(z, y, u, tau) - want)) < 1e-10 * np.max(np.abs(want))
    # van_loan with the damping is the same reference
    assert np.allclose(van_loan(SYSTEM, gamma, 1e-3, ZETA)[0], expm(big * 1e-3)[:2 * N, :2 * N],
                       atol=1e-12)


def run(plant_zeta, model_zeta, method, n_steps):
    """``|z - zbar|^2`` per sample: a damped modal plant of N modes under a chirp."""
    z0 = np.tile(1 / (np.arange(1, N + 1) * SYSTEM.omega), 2)      # the paper's start
    plant = ModalPlant(SYSTEM, DT, z0, damping_ratio=plant_zeta)
    obs = build_observer(SYSTEM, method, DT, [6.0] * 5, 1e-6, 1e-3, damping_ratio=model_zeta)
    chirp = [InputSignal('chirp', 0, 1.0, 1.0, 50.0, 2.0)]
    e = np.empty(n_steps)
    for k in range(n_steps):
        u = input_vector(chirp, SYSTEM.n_inputs, plant.time)
        obs.fold_in(plant.output())
        obs.propagate(DT, u)
        plant.step(u)
        e[k] = np.sum((plant.state - obs.state) ** 2)
    return e


@pytest.mark.parametrize('method', ['sampled', 'kalman'])
def test_the_damped_model_removes_the_floor_of_a_damped_plant(method):
    # plant.damping_ratio = beam.damping_ratio = 0.002, plant.modes = N: round-off
    matched = run(ZETA, ZETA, method, 20000)
    assert matched[-1] < 1e-26 * matched[0]
    # the lossless model (beam.damping_ratio = 0) on the same plant: a floor
    lossless = run(ZETA, 0.0, method, 20000)
    assert np.median(lossless[-5000:]) > 1e-5 * lossless[0]


def test_the_estimator_path_uses_beam_damping_ratio():
    """make_observer (the observer node, replay) builds the damped model from the settings."""
    st = settings(**{'beam.damping_ratio': ZETA, 'plant.damping_ratio': ZETA})
    obs = make_observer(st.system(), st)
    ref = Observer(SYSTEM, st.gains, 1.0 / st['observer.rate'], damping_ratio=ZETA)
    plant = ModalPlant(SYSTEM, DT, np.tile(1 / SYSTEM.omega, 2), damping_ratio=ZETA)
    for _ in range(200):
        y = plant.output()
        for o in (obs, ref):
            o.fold_in(y)
            o.propagate(DT, None)
        plant.step()
    assert np.array_equal(obs.state, ref.state)


@pytest.mark.parametrize('bad', [-0.1, 1.0, float('nan')])
def test_bad_damping_ratio_is_refused_by_name(bad):
    with pytest.raises(ParameterError, match='beam.damping_ratio'):
        settings(**{'beam.damping_ratio': bad})
    with pytest.raises(ParameterError, match='damping_ratio'):
        Observer(SYSTEM, [6.0] * 5, DT, damping_ratio=bad)


def test_one_damped_mode_follows_the_closed_form():
    """
    A free mode decays as the textbook solution of ``q'' + 2 zeta w q' + w^2 q = 0``.

    ``q(0) = q0``, ``q'(0) = 0``: ``q = q0 exp(-zeta w t) (cos wd t + zeta w / wd sin wd t)``
    with ``wd = w sqrt(1 - zeta^2)`` (``xi = w q``), over 4 s (modes 1 and 2 fall to
    2e-2 and 2e-6).
    """
    zeta, tau, steps = 0.05, 1e-3, 4000
    w = SYSTEM.omega[:3]
    flow = DampedFlow(w, SYSTEM.b1[:3], tau, zeta)
    xi, eta = np.ones(3), np.zeros(3)          # q0 = 1 / w, q'(0) = 0
    t = tau * np.arange(1, steps + 1)
    got = np.empty((steps, 3))
    for k in range(steps):
        flow.apply(xi, eta)
        got[k] = xi
    s, wd = zeta * w, w * np.sqrt(1 - zeta ** 2)
    want = np.exp(-np.outer(t, s)) * (np.cos(np.outer(t, wd))
                                      + s / wd * np.sin(np.outer(t, wd)))
    assert np.max(np.abs(got - want)) < 1e-10
