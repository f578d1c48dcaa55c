"""
Exact flow of the modal system over a step, with zero-order-hold input.

Equation ``linsys``, ``z' = A z + B u`` with ``A z = (Omega eta, -Omega xi)``
and ``B u = (0, B1 u)``, decouples into one rotation per mode.  Over a step
``tau`` with ``u`` held constant::

    xi_j  <- cos(w tau) xi_j + sin(w tau) eta_j + (1 - cos(w tau)) / w (B1 u)_j
    eta_j <- -sin(w tau) xi_j + cos(w tau) eta_j + sin(w tau) / w (B1 u)_j

with ``w = omega_j``.  This is ``exp(A tau)`` plus the exact zero-order-hold
response, so it has no discretisation error.  Cost O(N (k + 1)) per step.
"""

import numpy as np


class ModalFlow:
    """
    Precomputed exact flow ``exp(A tau)`` (and its input response) for one `tau`.

    Parameters
    ----------
    omega : ndarray, shape (N,)
        Modal frequencies (rad/s).
    b1 : ndarray, shape (N, k + 1)
        Input matrix ``B1``.
    tau : float
        Step length (s), ``>= 0``.

    """

    def __init__(self, omega, b1, tau):
        self.tau = float(tau)
        theta = np.asarray(omega) * self.tau
        self.cos = np.cos(theta)
        self.sin = np.sin(theta)
        one_minus_cos = 2.0 * np.sin(0.5 * theta) ** 2
        self.input_xi = (one_minus_cos / omega)[:, None] * b1
        self.input_eta = (self.sin / omega)[:, None] * b1
        self._tmp = np.empty_like(self.cos)

    def apply(self, xi, eta, u=None):
        """
        Advance ``(xi, eta)`` in place by `tau` with input `u` held.

        Parameters
        ----------
        xi, eta : ndarray, shape (N,)
            Modified in place.
        u : ndarray, shape (k + 1,), optional
            Input held over the step; ``None`` means zero.

        """
        tmp = self._tmp
        np.multiply(self.sin, eta, out=tmp)
        eta *= self.cos
        eta -= self.sin * xi
        xi *= self.cos
        xi += tmp
        if u is not None:
            xi += self.input_xi @ u
            eta += self.input_eta @ u
