"""
Eigenvalues of ``A - F C`` polished on the ``r x r`` secular determinant.

``A - F C`` is the conservative ``A`` (one rotation by ``omega_j`` per mode)
minus the rank-``r`` term ``F C = C^T Gamma C``.  With ``g = Gamma^1/2 C1``
(``r x N``), ``(A - F C) (xi, eta) = lambda (xi, eta)`` reads

    lambda xi = Omega eta - g^T g xi,    lambda eta = -Omega xi.

Eliminating ``eta = -Omega xi / lambda`` gives ``((lambda^2 + Omega^2) /
lambda) xi = -g^T (g xi)``; with ``w = g xi`` this is ``xi = -D g^T w``,
``D = diag(lambda / (lambda^2 + omega_j^2))``, and ``w = g xi = -g D g^T w``:
every eigenvalue away from the poles ``+-i omega_j`` is a root of

    det S(lambda) = 0,    S(lambda) = I + g D(lambda) g^T,

(the Weinstein-Aronszajn identity ``det(I + X Y) = det(I + Y X)`` in matrix
form) and its eigenvector follows from the null vector ``w`` of ``S``:
``xi_j = -lambda q_j``, ``eta_j = omega_j q_j`` with ``q_j = (g^T w)_j /
((lambda - i omega_j)(lambda + i omega_j))``.

The terms are evaluated in the factored form ``(lambda - i omega_j)(lambda +
i omega_j)``, so that Newton's method on ``det S`` keeps the relative accuracy
of the real part of ``lambda`` (the damping), which a backward-stable dense
solver loses: its error is of order ``eps ||A - F C||``.  Used by
`beam_observer.studies.atlas` (decay rates) and
`beam_observer.studies.analysis` (the exact error ``e(t)``).
"""

from dataclasses import dataclass

from beam_observer.core.modal import validate_gains
import numpy as np

# Newton on the secular determinant: iterations and relative step tolerance.
NEWTON_ITERATIONS = 30
NEWTON_TOLERANCE = 1e-14
# A polished root farther than this (relative) from its dense start is another root.
FAR = 1e-3


def newton(evaluate, z0, pole_of, scale_of):
    """
    Newton's method on ``det M(z) (z - p)`` from the starts `z0` (vectorised).

    ``evaluate(z)`` returns ``M`` and ``dM/dz`` with shapes ``(m, r, r)``;
    ``pole_of(z)`` the nearest pole ``p`` of the secular matrix, removed so
    that a root next to a pole is a simple zero of a regular function.

    Returns
    -------
    z : ndarray of complex
        The last iterates.
    done : ndarray of bool
        Whether the step fell below ``NEWTON_TOLERANCE * scale_of(z)``.

    """
    z = np.array(z0, dtype=complex)
    done = np.zeros(z.size, bool)
    for _ in range(NEWTON_ITERATIONS):
        live = ~done
        if not live.any():
            break
        zl = z[live]
        mat, dmat = evaluate(zl)
        with np.errstate(all='ignore'):
            log_derivative = trace_solve(mat, dmat)
            p = pole_of(zl)
            log_derivative = log_derivative + np.where(np.isfinite(p), 1.0 / (zl - p), 0.0)
            step = -1.0 / log_derivative
        step = np.where(np.isfinite(step), step, 0.0)
        z[live] = zl + step
        small = np.abs(step) <= NEWTON_TOLERANCE * scale_of(z[live])
        done[np.flatnonzero(live)[small]] = True
    return z, done


def trace_solve(mat, dmat):
    """``tr(M^{-1} dM)`` per matrix; ``inf`` where ``M`` is exactly singular (a root)."""
    try:
        return np.trace(np.linalg.solve(mat, dmat), axis1=1, axis2=2)
    except np.linalg.LinAlgError:
        out = np.empty(mat.shape[0], complex)
        for i in range(mat.shape[0]):
            try:
                out[i] = np.trace(np.linalg.solve(mat[i], dmat[i]))
            except np.linalg.LinAlgError:
                out[i] = np.inf
        return out


def null_vector(mat):
    """Right singular vector of the smallest singular value of each ``r x r`` matrix."""
    _, _, vh = np.linalg.svd(mat)
    return vh[..., -1, :].conj()


def continuous_secular(omega, g):
    """
    Return ``evaluate`` and ``pole_of`` of ``S(lambda) = I + g D(lambda) g^T`` for `newton`.

    Parameters
    ----------
    omega : ndarray, shape (N,)
        ``omega_j``.
    g : ndarray, shape (r, N)
        ``Gamma^1/2 C1``.

    Returns
    -------
    evaluate : callable
        ``lambda (m,) -> (S, dS/dlambda)``, each ``(m, r, r)``.
    pole_of : callable
        ``lambda (m,) -> i omega_j`` nearest in imaginary part.

    """
    r = g.shape[0]

    def evaluate(lam):
        lam = lam[:, None]
        den = (lam - 1j * omega) * (lam + 1j * omega)
        d = lam / den
        dd = (omega ** 2 - lam ** 2) / den ** 2
        mat = np.eye(r) + np.einsum('sj,mj,tj->mst', g, d, g)
        return mat, np.einsum('sj,mj,tj->mst', g, dd, g)

    def pole_of(lam):
        j = np.argmin(np.abs(lam.imag[:, None] - omega), axis=1)
        return 1j * omega[j]

    return evaluate, pole_of


def polish_continuous(omega, g, start):
    """
    Polish dense eigenvalues of ``A - F C`` by Newton on ``det S``.

    Parameters
    ----------
    omega, g : ndarray
        As for `continuous_secular`.
    start : ndarray of complex
        Dense eigenvalues (the starts).

    Returns
    -------
    lam : ndarray of complex
        The polished roots; a start is kept where Newton wandered farther
        than ``FAR`` (relative) from it, having found another root.
    ok : ndarray of bool
        Whether Newton converged near its start.

    """
    start = np.asarray(start, dtype=complex)
    evaluate, pole_of = continuous_secular(omega, g)
    lam, ok = newton(evaluate, start, pole_of, lambda z: np.maximum(np.abs(z), 1.0))
    far = ~np.isfinite(lam) | (np.abs(lam - start) > FAR * np.maximum(np.abs(start), 1.0))
    return np.where(far, start, lam), ok & ~far


# The modal solution is used only if every eigenvalue has a condition number
# (`ErrorModes.condition`) below this, ...
MODAL_CONDITION_LIMIT = 1e6
# ... every eigenpair has a relative residual below this, ...
MODAL_RESIDUAL_LIMIT = 1e-10
# ... no two eigenvalues agree to this relative accuracy, ...
MODAL_DISTINCT = 1e-8
# ... and the modes reproduce e(0) to this relative accuracy.
MODAL_RECONSTRUCTION_LIMIT = 1e-10


@dataclass(frozen=True)
class ErrorModes:
    """
    Eigendecomposition of ``A - F C`` for the closed-form ``e(t)``.

    One entry per eigenvalue with ``Im lambda >= 0``; the conjugates are
    implied.

    Attributes
    ----------
    eigenvalues : ndarray of complex, shape (m,)
        ``lambda_k`` (real ones with zero imaginary part).
    vectors : ndarray of complex, shape (m, 2N)
        Unit right eigenvectors ``v_k`` (rows), ordered ``(xi, eta)``; real
        for real ``lambda_k``.
    weights : ndarray, shape (m,)
        1 for a real eigenvalue, 2 for a conjugate pair (``e`` sums ``2 Re``).
    condition : float
        Largest eigenvalue condition number ``1 / |v_k^T J v_k|`` (unit
        ``v_k``; ``J v_k`` is the left eigenvector, see `coefficients`).  The
        2-norm condition number of the ``2N x 2N`` eigenvector matrix lies
        between it and ``2N`` times it.
    residual : float
        Largest ``||(A - F C) v - lambda v|| / ((|lambda| + ||F C||) ||v||)``.
    refined : bool
        Whether Newton converged for every eigenvalue.
    reason : str
        Empty if the decomposition is usable, else why not.

    """

    eigenvalues: np.ndarray
    vectors: np.ndarray
    weights: np.ndarray
    condition: float
    residual: float
    refined: bool
    reason: str

    @property
    def usable(self):
        """Whether `exact_error` may use these modes."""
        return not self.reason

    def coefficients(self, e0):
        """
        Return ``c = V^-1 e0`` from the left eigenvectors ``u_k = J v_k``.

        ``J (A - F C) J = (A - F C)^T`` with ``J = diag(I, -I)``, so ``J v_k``
        is a left eigenvector for ``lambda_k`` and ``c_k = v_k^T J e0 / v_k^T J
        v_k`` (plain transposes, no conjugation).
        """
        n = self.vectors.shape[1] // 2
        jv = np.concatenate([self.vectors[:, :n], -self.vectors[:, n:]], axis=1)
        return (jv @ e0) / np.sum(jv * self.vectors, axis=1)

    def evaluate(self, times, coef):
        """
        Return ``e(t) = sum_k w_k Re(c_k exp(lambda_k t) v_k)`` at `times`.

        Parameters
        ----------
        times : ndarray, shape (m_t,)
            Times (s).
        coef : ndarray of complex, shape (m,)
            From `coefficients`.

        Returns
        -------
        ndarray, shape (m_t, 2N)

        """
        p = np.exp(np.outer(times, self.eigenvalues)) * (self.weights * coef)
        return p.real @ self.vectors.real - p.imag @ self.vectors.imag


def error_modes(system, gains):
    """
    Eigendecomposition of ``A - F C`` with polished eigenvalues (`ErrorModes`).

    The dense eigenvalues start Newton's method on the secular determinant
    ``det S(lambda)``, ``S = I + g D(lambda) g^T``, ``g = Gamma^1/2 C1``
    (`beam_observer.core.secular`).  Each eigenvector follows from the
    null vector ``w`` of ``S(lambda)``: ``xi_j = -lambda q_j``, ``eta_j =
    omega_j q_j``, ``q_j = (g^T w)_j / ((lambda - i omega_j)(lambda + i
    omega_j))``.

    Returns the `ErrorModes` of the model `system` with the gains `gains`
    (``gamma_s > 0``); its ``reason`` says why the modes are not to be
    used, if so.

    Notes
    -----
    Checked against a 30-digit reference (``test/test_exact_error.py``, and
    row 2 of ``bench/RESULTS.md``): at N = 40, gamma = 6 the imaginary parts
    are within ``eps |lambda|``, the real parts (dampings) within a relative
    ``5e-16`` (median; ``1e-13`` for the worst), the eigenvectors within
    ``1e-14``, and ``||e(t)||^2`` within ``1.3e-13`` over 60 s.  A mode
    that the outputs barely see (``|c_sj|`` some 1e-6 of the others) has
    its eigenvector, and so its share of ``e(t)``, only to about 1e-10; a mode
    that no output sees makes the decomposition unusable (the secular
    matrix has no pole there) and `exact_error` falls back on ``expm``.

    """
    gamma = validate_gains(gains, system.n_outputs)
    omega, g = system.omega, np.sqrt(gamma)[:, None] * system.c1
    values = np.linalg.eigvals(system.error_generator(gamma))
    start = values[values.imag >= 0]
    real = start.imag == 0
    with np.errstate(all='ignore'):
        lam, ok = polish_continuous(omega, g, start)
        # Newton's pole term is complex: a real root keeps a rounding-level imaginary part.
        ok &= ~real | (np.abs(lam.imag) <= MODAL_DISTINCT * np.maximum(np.abs(lam), 1.0))
        lam = np.where(real, lam.real + 0j, lam)
        mat, _ = continuous_secular(omega, g)[0](lam)
        q = (null_vector(mat) @ g) / ((lam[:, None] - 1j * omega) * (lam[:, None] + 1j * omega))
        vec = np.concatenate([-lam[:, None] * q, omega * q], axis=1)
        vec /= np.linalg.norm(vec, axis=1)[:, None]
        # Unit phase on the largest entry; a real eigenvalue then has a real vector.
        big = vec[np.arange(lam.size), np.argmax(np.abs(vec), axis=1)]
        vec *= (np.abs(big) / big)[:, None]
    vec = np.where(real[:, None], vec.real + 0j, vec)
    weights = np.where(real, 1.0, 2.0)
    if not np.all(np.isfinite(vec)):
        return ErrorModes(lam, vec, weights, np.inf, np.inf, bool(ok.all()),
                          'an eigenvector is not finite')
    n = system.n_modes
    xi, eta = vec[:, :n], vec[:, n:]
    res = np.hstack([omega * eta - (xi @ g.T) @ g - lam[:, None] * xi,
                     -omega * xi - lam[:, None] * eta])
    residual = float(np.max(np.linalg.norm(res, axis=1)
                            / (np.abs(lam) + np.linalg.norm(g, 2) ** 2)))
    # 1 / |v^T J v| is the condition number of lambda (unit v, left vector J v).
    with np.errstate(divide='ignore'):
        condition = float(np.max(1.0 / np.abs(np.sum(xi * xi - eta * eta, axis=1))))
    spectrum = np.concatenate([lam, lam[~real].conj()])
    gap = np.abs(spectrum[:, None] - spectrum[None, :]) + np.diag(np.full(spectrum.size, np.inf))
    if spectrum.size != 2 * n:
        reason = f'{spectrum.size} eigenvalues for 2N = {2 * n}'
    elif np.any(gap <= MODAL_DISTINCT * np.maximum(np.abs(spectrum), 1.0)[:, None]):
        reason = f'two eigenvalues within {MODAL_DISTINCT:g} (relative) of each other'
    elif not ok.all():
        reason = f'Newton did not converge for {int(np.sum(~ok))} eigenvalue(s)'
    elif not condition <= MODAL_CONDITION_LIMIT:
        reason = f'eigenvalue condition number {condition:.1e}'
    elif not residual <= MODAL_RESIDUAL_LIMIT:
        reason = f'eigenpair residual {residual:.1e}'
    else:
        reason = ''
    return ErrorModes(lam, vec, weights, condition, residual, bool(ok.all()), reason)
