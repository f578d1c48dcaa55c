"""
The assumed model and the exact sampled-data model of identification.

The free keys and their start values (`start_values`, `model_of`); the
forward model: per mode, the exact zero-order-hold flow of
`beam_observer.core.plant.DampedFlow` as one second-order filter
(`forced_modes`), the free response (`free_poles`, `free_basis`) and its
linear least-squares removal (`_Projector`, variable projection).
"""

from dataclasses import replace
import math

from beam_observer.core.beam import BeamParameters
from beam_observer.studies.identify.data import _cut, IdentifyError
import numpy as np


DEFAULT_FREE = ('beam.bending_stiffness', 'beam.linear_density', 'beam.body_mass',
                'beam.spring_stiffness', 'beam.damping_ratio')
#: Modes of the fitting model.  Curvature outputs converge slowly in the modes (the
#: static curvature of mode j falls as 1 / j^2): 60 modes (to 12 kHz on the default
#: beam) keep the truncation bias of the identified values below 1e-5 (docs/identify.md).
FIT_MODES = 60
#: Damping ratio the fit starts from when the start value is 0 (the log needs > 0).
DAMPING_START = 1e-3
_SCALARS = ('length', 'body_position', 'linear_density', 'bending_stiffness', 'body_mass',
            'spring_stiffness')
_LISTS = ('sensor_positions', 'patch_starts', 'patch_ends')
_STRUCTURAL = ('beam.bending_stiffness', 'beam.linear_density', 'beam.body_mass',
               'beam.spring_stiffness', 'beam.body_position')
_SYMBOLS = {'beam.bending_stiffness': 'EI', 'beam.linear_density': 'rho',
            'beam.body_mass': 'm', 'beam.spring_stiffness': 'kappa',
            'beam.damping_ratio': 'zeta', 'beam.body_position': 'l0'}
UNITS = {'beam.bending_stiffness': 'N m^2', 'beam.linear_density': 'kg/m',
         'beam.body_mass': 'kg', 'beam.spring_stiffness': 'N/m', 'beam.damping_ratio': '',
         'beam.body_position': 'm', 'beam.sensor_positions': 'm', 'beam.patch_starts': 'm',
         'beam.patch_ends': 'm'}


def _values(settings):
    return dict(settings if isinstance(settings, dict) else settings.values)


def base_beam(values):
    """`BeamParameters` of the ``beam.*`` entries of a flat dict of values."""
    kwargs = {k: values[f'beam.{k}'] for k in _SCALARS if f'beam.{k}' in values}
    kwargs.update({k: tuple(values[f'beam.{k}']) for k in _LISTS if f'beam.{k}' in values})
    return BeamParameters(**kwargs)


def _parse_key(key):
    """``beam.sensor_positions[2]`` -> (``sensor_positions``, 2); scalars -> (name, None)."""
    name, index = key, None
    if key.endswith(']') and '[' in key:
        name, _, rest = key[:-1].partition('[')
        if not rest.isdigit():
            raise IdentifyError(f'--free {_cut(key)}: expected KEY or KEY[INDEX]')
        index = int(rest)
    if not name.startswith('beam.'):
        raise IdentifyError(f'--free {_cut(key)}: only beam.* parameters can be identified')
    field_ = name[len('beam.'):]
    if field_ == 'damping_ratio' and index is None:
        return field_, None
    if field_ in _SCALARS[1:] and index is None:
        return field_, None
    if field_ in _LISTS:
        if index is None:
            raise IdentifyError(f'--free {_cut(key)}: name one element, e.g. {name}[0]')
        return field_, index
    raise IdentifyError(f'--free {_cut(key)}: not an identifiable parameter (one of '
                        f'{", ".join(DEFAULT_FREE)}, beam.body_position, '
                        'beam.sensor_positions[i], beam.patch_starts[i], beam.patch_ends[i])')


def start_values(values, free):
    """Start value of each free key (``beam.damping_ratio`` 0 if the config has none)."""
    beam = base_beam(values)
    out = []
    for key in free:
        name, index = _parse_key(key)
        if name == 'damping_ratio':
            out.append(float(values.get('beam.damping_ratio', 0.0)))
        elif index is None:
            out.append(float(getattr(beam, name)))
        else:
            seq = getattr(beam, name)
            if index >= len(seq):
                raise IdentifyError(f'--free {_cut(key)}: the config has {len(seq)} '
                                    f'{name.replace("_", " ")}')
            out.append(float(seq[index]))
    return np.array(out)


def model_of(values, free, theta):
    """Return the beam and the damping ratio of the free keys at `theta` (others: `values`)."""
    beam = base_beam(values)
    zeta = float(values.get('beam.damping_ratio', 0.0))
    scal, lists = {}, {k: list(getattr(beam, k)) for k in _LISTS}
    for key, v in zip(free, theta):
        name, index = _parse_key(key)
        if name == 'damping_ratio':
            zeta = float(v)
        elif index is None:
            scal[name] = float(v)
        else:
            lists[name][index] = float(v)
    return replace(beam, **scal, **{k: tuple(v) for k, v in lists.items()}), zeta


# -- the exact sampled-data model -------------------------------------------------------
def _mode_filters(omega, zeta, dt):
    """
    Per mode, the exact ZOH step ``x_{k+1} = Phi x_k + g v_k`` of ``(xi_j, eta_j)``.

    The map of `beam_observer.core.plant.DampedFlow` (the plant's damped flow,
    one implementation), read off it: ``Phi = [[m11, m12], [m21, m22]]`` and
    ``g`` its held-input response to ``v_k = (B1 u_k)_j = 1``.
    Returns ``m11, m12, m21, m22, g_xi, g_eta`` (arrays over the modes).
    """
    from beam_observer.core.plant import DampedFlow
    w = np.asarray(omega, float)
    flow = DampedFlow(w, np.ones((w.size, 1)), dt, zeta)
    return (flow.m11, flow.m12, flow.m21, flow.m22, flow.input_xi[:, 0],
            flow.input_eta[:, 0])


def forced_modes(system, zeta, dt, u):
    """
    ``xi_j(t_k)`` of every mode from a zero state with `u` held over each step.

    One second-order filter per mode (`scipy.signal.lfilter`): ``xi(z) / v(z) =
    (g_xi z + m12 g_eta - m22 g_xi) / (z^2 - (m11 + m22) z + det Phi)``.

    Returns
    -------
    ndarray, shape (n, M)

    """
    from scipy.signal import lfilter
    m11, m12, m21, m22, g_xi, g_eta = _mode_filters(system.omega, zeta, dt)
    v = system.b1 @ np.asarray(u, float).T                # (M, n): (B1 u_k)_j
    out = np.empty_like(v)
    for j in range(v.shape[0]):
        b = [0.0, g_xi[j], m12[j] * g_eta[j] - m22[j] * g_xi[j]]
        a = [1.0, -(m11[j] + m22[j]), m11[j] * m22[j] - m12[j] * m21[j]]
        out[j] = lfilter(b, a, v[j])
    return out.T


def free_poles(omega, zeta, step):
    """
    ``q_j = exp((-zeta omega_j + i omega_dj) step)``: mode j's free motion over `step` seconds.

    ``xi_j(t_0 + i step) = Re(a_j q_j^i)`` for a complex amplitude ``a_j``
    set by the initial state (``omega_dj = omega_j sqrt(1 - zeta^2)``).
    """
    w = np.asarray(omega, float)
    return np.exp((-zeta * w + 1j * w * math.sqrt(1.0 - zeta * zeta)) * step)


def free_basis(omega, zeta, dt, n):
    """
    ``exp(-zeta omega t_k) (cos, sin)(omega_d t_k)`` per mode: the span of the free motion.

    Returns two arrays of shape (n, M).
    """
    z = _powers(free_poles(omega, zeta, dt), n)
    return z.real, z.imag


def _powers(q, n, block=64):
    """
    ``q_j^i`` for ``i = 0 .. n - 1``: shape (n, M).

    ``q^(b m + i) = q^(b m) q^i`` with both factors from the logarithm (no
    error accumulated along the record, one complex product per entry).
    """
    lq = np.log(np.asarray(q, complex))[None, :]
    inner = np.exp(np.arange(block, dtype=float)[:, None] * lq)
    outer = np.exp(np.arange(0, n, block, dtype=float)[:, None] * lq)
    return (outer[:, None, :] * inner[None, :, :]).reshape(-1, lq.size)[:n]


def _geometric(mu, n):
    """``sum_{i < n} exp(mu i)`` elementwise (complex `mu`; ``n`` where ``mu == 0``)."""
    small = mu == 0
    den = np.expm1(np.where(small, 1.0, mu))
    return np.where(small, float(n), np.expm1(n * mu) / den)


def simulate_outputs(system, zeta, dt, u, initial_state=None):
    """``y_k = C1 xi(t_k)`` of the exact ZOH model (no noise), from `initial_state` or zero."""
    xi = forced_modes(system, zeta, dt, u)
    if initial_state is not None:
        n_modes = system.n_modes
        m11, m12, _, m22, _, _ = _mode_filters(system.omega, zeta, dt)
        z = np.asarray(initial_state, float)
        xi0, eta0 = z[:n_modes], z[n_modes:]
        c, s = free_basis(system.omega, zeta, dt, xi.shape[0])
        w = np.asarray(system.omega)
        wd = w * math.sqrt(1 - zeta * zeta)
        # Phi^k_11 = env (cos + zeta w sin / wd), Phi^k_12 = env w sin / wd
        xi += c * xi0 + s * ((zeta * w * xi0 + w * eta0) / wd)
    return xi @ system.c1.T


class _Projector:
    """
    Least-squares removal of the free response of the model modes (variable projection).

    The initial state of every model mode enters the outputs linearly,
    ``y_s(i) = sum_j W_sj (c_j Re q_j^i + d_j Im q_j^i)`` (`free_poles`), and
    is fitted at every trial.  The Gram matrix of that basis is formed in
    closed form (geometric sums of ``q_j q_l`` and ``q_j conj(q_l)``: O(M^2),
    not O(n M^2)); a direction of it below ``1e-10`` of the largest (two
    modes that alias onto one sampled frequency) is left out.
    """

    def __init__(self, c1, weights, poles, n):
        self.c1w = c1 * weights[:, None]                     # (r, M), weighted outputs
        ww = self.c1w.T @ self.c1w                           # (M, M)
        lq = np.log(poles)
        s_a = _geometric(lq[:, None] + lq[None, :], n)             # sum q_j^i q_l^i
        s_b = _geometric(lq[:, None] + np.conj(lq)[None, :], n)    # sum q_j^i conj(q_l)^i
        cc = 0.5 * (s_a + s_b).real
        ss = 0.5 * (s_b - s_a).real
        cs = 0.5 * (s_a - s_b).imag                                # sum Re q_j^i Im q_l^i
        gram = np.block([[cc * ww, cs * ww], [cs.T * ww, ss * ww]])
        scale = np.sqrt(np.maximum(np.diag(gram), 1e-300))
        self.scale = scale
        g = gram / scale[:, None] / scale[None, :]
        evals, evecs = np.linalg.eigh(g)
        keep = evals > 1e-10 * evals.max()
        self.inv = (evecs[:, keep] / evals[keep]) @ evecs[:, keep].T
        self.z = _powers(poles, n)                           # (n, M) complex

    def __call__(self, res):
        """Return `res` (n, r, weighted) less its projection on the free response."""
        proj = res @ self.c1w                                # (n, M)
        rhs = np.concatenate([np.einsum('km,km->m', self.z.real, proj),
                              np.einsum('km,km->m', self.z.imag, proj)]) / self.scale
        coef = (self.inv @ rhs) / self.scale
        m = self.z.shape[1]
        xi = self.z.real * coef[:m] + self.z.imag * coef[m:]
        return res - xi @ self.c1w.T, coef
