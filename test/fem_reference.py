"""
Independent finite-element reference for a pinned beam carrying a body and a spring.

Used only by the tests. Euler-Bernoulli beam on ``[0, l]``, pinned at both ends, with a
lumped mass ``m`` and a grounded spring ``kappa`` at ``x = l0``. Hermite-cubic elements
with the consistent mass matrix, generalized eigenproblem ``K v = omega**2 M v``.

Numerics: a dense ``eigh(K, M)`` loses about ``eps * omega_max**2 / omega_1**2`` (relative)
on the low modes, i.e. ~1e-5 at 400 elements. Instead ``K = G^T G`` (``G`` = exact
element curvature factor, spring row ``sqrt(kappa)``) and ``M = R^T R`` (Cholesky), and
``omega`` are the singular values of ``G R^-1``: relative error ~ ``eps * omega_max /
omega_1``. The eigenvectors ``R^-1 u`` are those of ``eigh(K, M)``, M-orthonormal.
"""

import numpy as np
import scipy.linalg


def _factors(length, body_position, linear_density, bending_stiffness,
             body_mass, spring_stiffness, n_elements):
    """Return ``(x_nodes, A, R, free, dof_scale)`` with ``omega_j = svd(A)``."""
    l, l0 = float(length), float(body_position)
    if not 0.0 < l0 < l:
        raise ValueError('body_position must lie strictly inside (0, length)')
    n1 = max(2, int(round(n_elements * l0 / l)))
    n2 = max(2, int(n_elements) - n1)
    x = np.concatenate([np.linspace(0.0, l0, n1 + 1), np.linspace(l0, l, n2 + 1)[1:]])
    h = np.diff(x)[:, None]
    n_el, n_dof = h.size, 2 * x.size
    # DOFs per node: (w, s * w'), s = l / n_el, so that all DOFs have comparable scale.
    s = l / n_el
    m_ref = np.array([[156.0, 22.0, 54.0, -13.0], [22.0, 4.0, 13.0, -3.0],
                      [54.0, 13.0, 156.0, -22.0], [-13.0, -3.0, -22.0, 4.0]])
    hp = np.concatenate([np.ones_like(h), h / s, np.ones_like(h), h / s], axis=1)
    m_el = linear_density * h[:, :, None] / 420.0 * m_ref * hp[:, :, None] * hp[:, None, :]
    # int EI w''^2 dx = h EI (mean^2 + half_diff^2 / 3) over an element (w'' is linear).
    c_mean = np.sqrt(bending_stiffness * h) * np.array([0.0, -1.0, 0.0, 1.0]) / h ** 2 * hp
    c_diff = (np.sqrt(bending_stiffness * h / 3.0) * np.array([6.0, 3.0, -6.0, 3.0])
              / h ** 2 * hp)
    dofs = 2 * np.arange(n_el)[:, None] + np.arange(4)[None, :]
    mass = np.zeros((n_dof, n_dof))
    np.add.at(mass, (dofs[:, :, None], dofs[:, None, :]), m_el)
    curv = np.zeros((2 * n_el + 1, n_dof))
    rows = np.arange(n_el)[:, None]
    curv[2 * rows, dofs] = c_mean
    curv[2 * rows + 1, dofs] = c_diff
    body_dof = 2 * n1
    curv[-1, body_dof] = np.sqrt(spring_stiffness)
    mass[body_dof, body_dof] += body_mass
    free = np.setdiff1d(np.arange(n_dof), [0, n_dof - 2])  # pinned: w = 0 at both ends
    chol = scipy.linalg.cholesky(mass[np.ix_(free, free)], lower=False)
    a_mat = scipy.linalg.solve_triangular(chol, curv[:, free].T, trans='T', lower=False).T
    dof_scale = np.tile([1.0, 1.0 / s], x.size)
    return x, a_mat, chol, free, dof_scale


def fem_frequencies(length, body_position, linear_density, bending_stiffness,
                    body_mass, spring_stiffness, n_elements=400, n_modes=10):
    """
    Return the first ``n_modes`` natural angular frequencies (rad/s), ascending.

    Parameters
    ----------
    length, body_position : float
        Beam length ``l`` and body abscissa ``l0`` in ``(0, l)`` (m).
    linear_density, bending_stiffness : float
        ``rho`` (kg/m) and ``EI`` (N m^2).
    body_mass, spring_stiffness : float
        Lumped mass ``m`` (kg) and grounded spring ``kappa`` (N/m) at ``l0``, both >= 0.
    n_elements : int
        Approximate total element count (split proportionally, >= 2 on each side of ``l0``).
    n_modes : int
        Number of modes returned.

    Returns
    -------
    numpy.ndarray
        ``omega_j``, shape ``(n_modes,)``.

    """
    _, a_mat, _, _, _ = _factors(length, body_position, linear_density, bending_stiffness,
                                 body_mass, spring_stiffness, n_elements)
    return scipy.linalg.svdvals(a_mat)[::-1][:n_modes]


def fem_mode_shapes(length, body_position, linear_density, bending_stiffness,
                    body_mass, spring_stiffness, n_elements=400, n_modes=10):
    """
    Return nodal mode shapes, M-orthonormal as ``eigh(K, M)`` would give them.

    Parameters are as in :func:`fem_frequencies`.

    Returns
    -------
    x_nodes : numpy.ndarray
        Node abscissae, shape ``(n_nodes,)``; ``l0`` is one of them.
    omega : numpy.ndarray
        Angular frequencies, shape ``(n_modes,)``, ascending.
    W : numpy.ndarray
        ``W[j, i]`` is the displacement of mode ``j`` at node ``i``, normalised so that
        ``int rho W_i W_j dx + m W_i(l0) W_j(l0) = delta_ij``; the sign makes the slope
        at ``x = 0`` non-negative.

    """
    x, a_mat, chol, free, dof_scale = _factors(
        length, body_position, linear_density, bending_stiffness,
        body_mass, spring_stiffness, n_elements)
    _, sig, vh = scipy.linalg.svd(a_mat, full_matrices=False)
    omega, u = sig[::-1][:n_modes], vh[::-1][:n_modes].T
    full = np.zeros((2 * x.size, n_modes))
    full[free] = scipy.linalg.solve_triangular(chol, u, lower=False)
    full *= dof_scale[:, None] * np.where(full[1] < 0.0, -1.0, 1.0)
    return x, omega, full[0::2].T.copy()
