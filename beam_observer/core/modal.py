"""
The modal system ``linsys``-``output`` and the observer gain ``obsmatr``.

State ``z = (xi, eta)`` with ``xi, eta`` in R^N (truncation to the first N
modes), ``A z = (Omega eta, -Omega xi)``, ``B u = (0, B1 u)``, ``C z = C1
xi``.  The observer gain is ``F = (f; g)`` with ``f_js = gamma_s c_sj`` and
``g = 0`` (equation ``obsmatr``), i.e. ``F = C^T Gamma`` and ``F C = C^T
Gamma C`` with ``Gamma = diag(gamma_s)``.

Everything is kept structured (a vector ``omega`` and the small matrices
``B1``, ``C1``); the dense ``2N x 2N`` operators are built only on request.
"""

from dataclasses import dataclass

from beam_observer.core.beam import solve_spectrum
from beam_observer.core.coefficients import input_matrix, input_names, output_matrix, output_names
from beam_observer.core.errors import ParameterError
from beam_observer.core.sizes import ModalShape
import numpy as np


@dataclass(frozen=True)
class ModalSystem(ModalShape):
    """
    Truncated modal model of the beam.

    Attributes
    ----------
    omega : ndarray, shape (N,)
        ``omega_j`` (rad/s).
    b1 : ndarray, shape (N, k + 1)
        ``B1``; column 0 is the body force.
    c1 : ndarray, shape (r, N)
        ``C1``; row 0 is the body displacement output.
    output_model : str
        ``paper`` or ``physical`` (see `beam_observer.core.coefficients`).
    output_names, input_names : tuple of str
    spectrum : Spectrum or None
        Mode shapes, when built from a beam.

    """

    omega: np.ndarray
    b1: np.ndarray
    c1: np.ndarray
    output_model: str = 'paper'
    output_names: tuple = ()
    input_names: tuple = ()
    spectrum: object = None

    @property
    def mode_names(self):
        """``mode_1 .. mode_N``."""
        return tuple(f'mode_{j + 1}' for j in range(self.n_modes))

    def truncated(self, n_modes):
        """Return the same system with only the first `n_modes` modes."""
        return ModalSystem(self.omega[:n_modes], self.b1[:n_modes], self.c1[:, :n_modes],
                           self.output_model, self.output_names, self.input_names,
                           self.spectrum)

    def output(self, xi):
        """``y = C1 xi`` (equation ``output``)."""
        return self.c1 @ xi

    def a_matrix(self):
        """Dense ``A`` (2N x 2N), ordered ``(xi, eta)``."""
        n = self.n_modes
        a = np.zeros((2 * n, 2 * n))
        a[:n, n:] = np.diag(self.omega)
        a[n:, :n] = -np.diag(self.omega)
        return a

    def b_matrix(self):
        """Dense ``B`` (2N x (k + 1))."""
        return np.vstack([np.zeros_like(self.b1), self.b1])

    def c_matrix(self):
        """Dense ``C`` (r x 2N)."""
        return np.hstack([self.c1, np.zeros_like(self.c1)])

    def gain_matrix(self, gains):
        """Observer gain ``F = (f; g)``, ``f_js = gamma_s c_sj``, ``g = 0`` (``obsmatr``)."""
        gamma = validate_gains(gains, self.n_outputs)
        return np.vstack([self.c1.T * gamma[None, :], np.zeros((self.n_modes, self.n_outputs))])

    def error_generator(self, gains):
        """Dense ``A - F C``, the generator of the error dynamics ``error``."""
        return self.a_matrix() - self.gain_matrix(gains) @ self.c_matrix()


def validate_gains(gains, n_outputs):
    """
    Return `gains` as a float array after checking it, else raise `ParameterError`.

    Parameters
    ----------
    gains : sequence of float
        ``gamma_s``, one per output, each finite and ``> 0``.
    n_outputs : int
        ``r``.

    """
    try:
        gamma = np.array(gains, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise ParameterError('gains', gains, f'{n_outputs} numbers > 0') from None
    if gamma.size != n_outputs:
        raise ParameterError('gains', gamma.tolist(),
                             f'{n_outputs} value{"s" * (n_outputs != 1)}, one per output '
                             f'(got {gamma.size})')
    if not np.all(np.isfinite(gamma)) or np.any(gamma <= 0):
        raise ParameterError('gains', gamma.tolist(), 'every gain finite and > 0')
    return gamma


def build_system(params, n_modes, output_model='paper'):
    """
    Build the modal system of a beam: spectrum, ``B1``, ``C1``.

    Parameters
    ----------
    params : BeamParameters
        The beam.
    n_modes : int
        ``N >= 1``.
    output_model : {'paper', 'physical'}
        See `beam_observer.core.coefficients`.

    Returns
    -------
    ModalSystem
        Frequencies, ``B1``, ``C1`` and the spectrum.

    """
    spectrum = solve_spectrum(params, n_modes)
    return ModalSystem(spectrum.omega, input_matrix(spectrum),
                       output_matrix(spectrum, output_model), output_model,
                       tuple(output_names(params)), tuple(input_names(params)), spectrum)
