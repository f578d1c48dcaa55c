"""
Modal input and output coefficients of equation ``prj`` (matrices B1 and C1).

With energy-normalised shapes (``||W_j|| = 1`` in the inner product of the
paper) the projection ``prj`` reads::

    q_j'' + omega_j^2 q_j = b_j0 u_0 + sum_p b_jp u_p,
    b_j0 = W_j(l0),
    b_jp = int psi_p W_j'' dx = W_j'(e_p) - W_j'(a_p)     (psi_p = indicator of [a_p, e_p])

Units: ``u_0`` is the force on the body (N); ``u_p`` is the bending moment of
piezo patch ``p`` (N m); ``W_j`` is in kg^-1/2, ``q_j`` in kg^1/2 m, and
``xi_j = omega_j q_j``, ``eta_j = q_j'`` in kg^1/2 m/s.

Outputs, two models (``output_model``):

``paper``
    ``y = C1 xi`` with ``c_1j = W_j(l0)``, ``c_sj = W_j''(l_{s-1})`` exactly as
    printed.  Because ``xi_j = omega_j q_j``, ``y_1 = sum_j omega_j q_j
    W_j(l0)`` is a frequency-weighted displacement (m/s) and ``y_s`` a
    frequency-weighted curvature (1/(m s)).
``physical``
    ``c_1j = W_j(l0) / omega_j``, ``c_sj = W_j''(l_{s-1}) / omega_j``, so that
    ``y_1 = w(l0, t)`` is the body displacement in m and ``y_s = w''(l_{s-1},
    t)`` the curvature at sensor ``s - 1`` in 1/m: what real sensors deliver.
"""

from beam_observer.core.errors import ParameterError
import numpy as np

OUTPUT_MODELS = ('paper', 'physical')


def input_matrix(spectrum):
    """
    Return ``B1`` (equation ``prj``), shape ``(N, k + 1)``.

    Column 0 is the body force ``u_0`` (``b_j0 = W_j(l0)``, kg^-1/2), column
    ``p`` the piezo patch ``p`` (``b_jp = W_j'(e_p) - W_j'(a_p)``,
    kg^-1/2 m^-1).
    """
    p = spectrum.params
    cols = [spectrum.at_body]
    if p.patch_starts:
        slope_end = spectrum.shapes(p.patch_ends, derivative=1)
        slope_start = spectrum.shapes(p.patch_starts, derivative=1)
        cols.extend((slope_end - slope_start).T)
    return np.column_stack(cols)


def output_matrix(spectrum, output_model='paper'):
    """
    Return ``C1``, shape ``(r, N)``, for ``y = C1 xi`` (see the module docstring).

    Row 0 is the body displacement output, rows ``1..r-1`` the curvature
    sensors at ``l_1..l_{r-1}``.
    """
    if output_model not in OUTPUT_MODELS:
        raise ParameterError('output_model', output_model, ' or '.join(OUTPUT_MODELS))
    p = spectrum.params
    rows = [spectrum.at_body[None, :]]
    if p.sensor_positions:
        rows.append(spectrum.shapes(p.sensor_positions, derivative=2).T)
    c1 = np.vstack(rows)
    if output_model == 'physical':
        c1 = c1 / spectrum.omega[None, :]
    return c1


def output_names(params):
    """Names of the outputs: ``body_displacement``, ``curvature_1``, ..."""
    curvatures = [f'curvature_{i + 1}' for i in range(len(params.sensor_positions))]
    return ['body_displacement'] + curvatures


def input_names(params):
    """Names of the inputs: ``body_force``, ``piezo_1``, ..."""
    return ['body_force'] + [f'piezo_{i + 1}' for i in range(len(params.patch_starts))]
