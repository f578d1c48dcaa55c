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
`beam_observer.model.atlas` (decay rates) and
`beam_observer.model.analysis` (the exact error ``e(t)``).
"""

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
    omega : ndarray, shape (N,)
        ``omega_j``.
    g : ndarray, shape (r, N)
        ``Gamma^1/2 C1``.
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
