"""
Exact zero-order-hold discretisation of ``observer`` for any step length.

With ``u`` and ``y`` held over a step of length ``tau`` the continuous
observer ``zbar' = (A - F C) zbar + B u + F y`` (``observer``, ``obsmatr``)
gives

    zbar(tau) = Phi(tau) zbar(0) + Gamma_u(tau) u + Gamma_y(tau) y,
    Phi = exp(M tau),  [Gamma_u, Gamma_y] = int_0^tau exp(M s) ds [B, F],

``M = A - F C``.  The matrix exponential of the Van Loan block ``[[M, B, F],
[0, 0, 0]] tau`` (`van_loan`) costs O(N^3) for every new ``tau``: with
jittered sample stamps every sample has a new one (927 us at N = 40 against
12.5 us for a cached step).  `ZohFlow` instead diagonalises ``M`` once,
``M = V Lambda V^-1``, so that for any ``tau``

    Phi(tau) = V exp(Lambda tau) V^-1,
    [Gamma_u, Gamma_y](tau) = V diag(tau phi1(lambda tau)) V^-1 [B, F],
    phi1(x) = (exp(x) - 1) / x,

and one step is two products with ``2N x 2N`` matrices, O(N^2), whatever
``tau``.  The eigenvalues are those of `beam_observer.core.secular.error_modes`
(dense start, Newton on the ``r x r`` secular determinant, eigenvectors from
its null vectors, ``V^-1`` from the left eigenvectors ``J v``), so the small
damping of the slow modes keeps its relative accuracy.  Where that
decomposition is not usable (an ill-conditioned eigenvector matrix, two
eigenvalues too close, a mode no output sees), `ZohFlow` falls back on
`van_loan` for each ``tau``.

With the model's modal damping ``beam.damping_ratio`` (``zeta > 0``) ``A``
is the damped ``A_d`` (``eta_j' = -omega_j xi_j - 2 zeta omega_j eta_j``,
`error_generator`); ``J M J = M^T`` still holds (the damping block is
diagonal), so the left eigenvectors are ``J v`` as before, but the secular
polish is that of the lossless beam: the eigenpairs come from a dense
eigendecomposition of ``M`` (`dense_error_modes`), checked by the same
reconstruction ``V V^-1 = I``, else `van_loan`.

Accuracy (default beam, ``output_model: paper``, gamma = 6, tau = 0.1 ms ..
10 ms).  Against a 30-digit mpmath eigendecomposition of ``M``
(``test/test_exact_error.py::test_zoh_step_matches_a_30_digit_reference``)
one step is right to 2e-15 of ``||zbar||`` at N = 6 and 16, where ``expm``
of the Van Loan block is off by up to 2e-14 and 3e-12.  At N = 40 (the same
reference, measured once: 7 min of mpmath, too long for a test) it is right
to 7e-15, ``expm`` to 4e-11 at tau = 1 ms and 3.6e-10 at 10 ms.  Against
``expm`` (``test/test_observer.py::test_zoh_flow_matches_van_loan``) the two
agree to 4e-13 (N = 6), 1.3e-11 (N = 16) and 1.2e-9 (N = 40, tau up to
0.1 s): the eigenvalues of ``M`` reach -1.2e9 there, and the difference is
``expm``'s own error, of order ``eps ||M tau||``.
"""

from beam_observer.core.flow import StepCache
from beam_observer.core.secular import error_modes, ErrorModes, MODAL_DISTINCT
import numpy as np
from scipy.linalg import expm

# The decomposition must reproduce the identity, V V^-1 = I, to this (max abs entry).
RECONSTRUCTION_LIMIT = 1e-9


def held_input_matrix(system, gamma):
    """``[B, F]`` with ``F = (C1^T Gamma; 0)`` (``obsmatr``), shape (2N, k + 1 + r)."""
    f = np.vstack([system.c1.T * gamma[None, :],
                   np.zeros((system.n_modes, system.n_outputs))])
    return np.hstack([system.b_matrix(), f])


def error_generator(system, gamma, damping_ratio=0.0):
    """
    Dense ``M = A_d - F C``: `ModalSystem.error_generator` with ``-2 zeta Omega`` on ``eta``.

    ``damping_ratio`` 0 gives ``system.error_generator(gamma)`` itself.
    """
    m = system.error_generator(gamma)
    if damping_ratio:
        n = system.n_modes
        idx = np.arange(n, 2 * n)
        m[idx, idx] -= 2.0 * damping_ratio * system.omega
    return m


def dense_error_modes(generator):
    """
    `ErrorModes` of ``M`` from ``numpy.linalg.eig`` (no secular polish), for the damped model.

    One entry per eigenvalue with ``Im >= 0`` (weight 2 for a complex pair, 1
    for a real one); ``reason`` is set when the count is not ``2N`` or two
    eigenvalues nearly coincide.
    """
    values, right = np.linalg.eig(generator)
    keep = values.imag >= 0
    lam, vec = values[keep], right[:, keep].T
    real = lam.imag == 0
    vec = np.where(real[:, None], vec.real + 0j, vec)
    vec /= np.linalg.norm(vec, axis=1)[:, None]
    weights = np.where(real, 1.0, 2.0)
    spectrum = np.concatenate([lam, lam[~real].conj()])
    gap = np.abs(spectrum[:, None] - spectrum[None, :]) + np.diag(np.full(spectrum.size, np.inf))
    reason = ''
    if spectrum.size != generator.shape[0]:
        reason = f'{spectrum.size} eigenvalues for 2N = {generator.shape[0]}'
    elif np.any(gap <= MODAL_DISTINCT * np.maximum(np.abs(spectrum), 1.0)[:, None]):
        reason = f'two eigenvalues within {MODAL_DISTINCT:g} (relative) of each other'
    elif not np.all(np.isfinite(vec)):
        reason = 'an eigenvector is not finite'
    return ErrorModes(lam, vec, weights, float('nan'), float('nan'), False, reason)


def van_loan(system, gamma, tau, damping_ratio=0.0):
    """
    ``Phi``, ``Gamma_u``, ``Gamma_y`` from ``expm`` of the Van Loan block (O(N^3)).

    `system`, `gamma` and `damping_ratio` as for `ZohFlow`; `tau` is the step (s).

    Returns
    -------
    phi : ndarray, shape (2N, 2N)
        ``exp((A - F C) tau)``.
    gam_u, gam_y : ndarray, shapes (2N, k + 1) and (2N, r)
        ``int_0^tau exp((A - F C) s) ds B`` and the same with ``F``.

    """
    n2, k1 = 2 * system.n_modes, system.n_inputs
    bf = held_input_matrix(system, gamma)
    big = np.zeros((n2 + bf.shape[1], n2 + bf.shape[1]))
    big[:n2, :n2] = error_generator(system, gamma, damping_ratio)
    big[:n2, n2:] = bf
    e = expm(big * tau)
    return e[:n2, :n2], e[:n2, n2:n2 + k1], e[:n2, n2 + k1:]


def phi1(x):
    """``(exp(x) - 1) / x`` elementwise for complex `x` (``expm1``: no cancellation near 0)."""
    x = np.asarray(x, dtype=complex)
    out = np.ones_like(x)
    nz = x != 0
    out[nz] = np.expm1(x[nz]) / x[nz]
    return out


class ZohFlow:
    """
    The zoh step of ``observer`` for any ``tau`` from one eigendecomposition.

    Parameters
    ----------
    system : ModalSystem
        The model.
    gamma : ndarray, shape (r,)
        ``gamma_s > 0`` (validated by the caller).
    damping_ratio : float
        ``zeta`` of the model (``beam.damping_ratio``): ``M = A_d - F C``.

    Attributes
    ----------
    modal : bool
        Whether the eigendecomposition is used (else every new ``tau``
        costs one `van_loan`).
    reason : str
        Why not, if not.
    expm_calls : int
        How many times `van_loan` has run (a test counts them).

    """

    def __init__(self, system, gamma, damping_ratio=0.0):
        self.system = system
        self.gamma = np.asarray(gamma, dtype=float)
        self.damping_ratio = float(damping_ratio)
        self.expm_calls = 0
        self._fallback = StepCache(self._build_van_loan)     # the one step-length cache
        if self.damping_ratio:
            modes = dense_error_modes(error_generator(system, self.gamma, self.damping_ratio))
        else:
            modes = error_modes(system, self.gamma)
        self.reason = modes.reason
        if not self.reason:
            self._set_modes(modes)
        self.modal = not self.reason

    def _set_modes(self, modes):
        n = self.system.n_modes
        v = modes.vectors                                     # (m, 2N), rows
        jv = np.concatenate([v[:, :n], -v[:, n:]], axis=1)    # left eigenvectors
        left = jv / np.sum(jv * v, axis=1)[:, None]           # c = left @ z
        self._lam = modes.eigenvalues
        # z = Re(V^T (w c)): the weights (2 for a conjugate pair) go into V^T.
        right = (v * modes.weights[:, None]).T                # (2N, m)
        left_bf = left @ held_input_matrix(self.system, self.gamma)
        self._right, self._left, self._left_bf = right, left, left_bf
        # The same in real arithmetic for `advance`, rows (and columns of V^T)
        # interleaved (Re, Im) so that a real product viewed as complex is c:
        # c = L z, s = c + Lambda^-1 L [B, F] (u, y), and with e1 = expm1(Lambda
        # tau), c' = exp(Lambda tau) c + (exp(Lambda tau) - 1) Lambda^-1 L [B, F]
        # (u, y) = c + e1 s.

        def interleave_rows(mat):
            return np.stack([mat.real, mat.imag], axis=1).reshape(2 * mat.shape[0], -1)

        k1 = self.system.n_inputs
        scaled = left_bf / self._lam[:, None]
        self._l2 = interleave_rows(left)
        self._l2_y = interleave_rows(scaled[:, k1:])
        self._l2_u = interleave_rows(scaled[:, :k1])
        self._r2 = interleave_rows(right.T.conj()).T.copy()
        back = (self._right @ left).real
        miss = float(np.max(np.abs(back - np.eye(2 * n))))
        if not np.all(np.isfinite(back)) or not miss <= RECONSTRUCTION_LIMIT:
            self.reason = f'V V^-1 differs from I by {miss:.1e}'

    def _build_van_loan(self, tau):
        self.expm_calls += 1
        return van_loan(self.system, self.gamma, tau, self.damping_ratio)

    def _van_loan(self, tau):
        return self._fallback(tau)

    def matrices(self, tau):
        """
        ``Phi(tau)``, ``Gamma_u(tau)``, ``Gamma_y(tau)`` (as `van_loan` returns them).

        O(N^3) (one ``2N x 2N`` product); `advance` applies a step in O(N^2).
        """
        if not self.modal:
            return self._van_loan(tau)
        e = np.exp(self._lam * tau)
        phi = (self._right * e) @ self._left
        gam = (self._right * (tau * phi1(self._lam * tau))) @ self._left_bf
        k1 = self.system.n_inputs
        return phi.real, gam.real[:, :k1], gam.real[:, k1:]

    def advance(self, z, y, u, tau):
        """
        Return ``Phi(tau) z + Gamma_u(tau) u + Gamma_y(tau) y`` (a new array).

        Parameters
        ----------
        z : ndarray, shape (2N,)
            ``zbar`` at the start of the step.
        y : ndarray, shape (r,)
            The output held over the step.
        u : ndarray, shape (k + 1,), or None
            The input held over the step (None: zero).
        tau : float
            Step (s), finite and ``> 0`` (checked by the caller).

        """
        if not self.modal:
            phi, gam_u, gam_y = self._van_loan(tau)
            out = phi @ z + gam_y @ y
            if u is not None:
                out += gam_u @ u
            return out
        c = np.dot(self._l2, z).view(complex)
        held = np.dot(self._l2_y, y)
        if u is not None:
            held += np.dot(self._l2_u, u)
        s = held.view(complex)
        s += c
        s *= np.expm1(self._lam * tau)
        s += c
        return np.dot(self._r2, s.view(float))


def zoh_matrices(system, gamma, tau, damping_ratio=0.0):
    """
    Exact discretisation of ``observer`` with ``u`` and ``y`` held over `tau`.

    A one-off `ZohFlow(system, gamma).matrices(tau)`; for many step lengths
    keep the `ZohFlow`.  Returns ``(phi, gam_u, gam_y)`` as `van_loan` does.

    """
    return ZohFlow(system, np.asarray(gamma, dtype=float), damping_ratio).matrices(tau)
