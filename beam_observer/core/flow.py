"""
Exact flow of the modal system over a step, with zero-order-hold input.

Equation ``linsys``, ``z' = A z + B u`` with ``A z = (Omega eta, -Omega xi)``
and ``B u = (0, B1 u)``, decouples into one rotation per mode.  Over a step
``tau`` with ``u`` held constant::

    xi_j  <- cos(w tau) xi_j + sin(w tau) eta_j + (1 - cos(w tau)) / w (B1 u)_j
    eta_j <- -sin(w tau) xi_j + cos(w tau) eta_j + sin(w tau) / w (B1 u)_j

with ``w = omega_j``.  This is ``exp(A tau)`` plus the exact zero-order-hold
response, so it has no discretisation error.  Cost O(N (k + 1)) per step.

In complex form, with ``w_j = xi_j + i eta_j``, the rotation is one product
``w_j <- exp(-i omega_j tau) w_j``: `ModalFlow.advance` works on such a
vector in a few vectorised operations (the observer's hot path), `apply` on
separate ``xi`` and ``eta`` arrays.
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
        self._tmp2 = np.empty_like(self.cos)
        # complex form: w = xi + i eta rotates by exp(-i theta); the input
        # response, rows interleaved (xi_1, eta_1, xi_2, ...) as in w.view(float)
        self.phase = self.cos - 1j * self.sin
        self._input_w = np.empty((2 * theta.size, self.input_xi.shape[1]))
        self._input_w[0::2] = self.input_xi
        self._input_w[1::2] = self.input_eta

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
        tmp, tmp2 = self._tmp, self._tmp2
        np.multiply(self.sin, eta, out=tmp)
        np.multiply(self.sin, xi, out=tmp2)
        eta *= self.cos
        eta -= tmp2
        xi *= self.cos
        xi += tmp
        if u is not None:
            xi += np.dot(self.input_xi, u)
            eta += np.dot(self.input_eta, u)

    def step_matrix(self, k):
        """
        Return ``M``: ``w.view(float) += M @ [d; u]`` adds ``R K d`` and the input response.

        ``R = exp(A tau)`` is the rotation of `advance`; rows are interleaved
        like ``w.view(float)`` (``xi_1, eta_1, xi_2, ...``).  Used by the
        observer to fuse the injection ``K d`` with the flow.

        Parameters
        ----------
        k : ndarray, shape (N, r)
            Matrix acting on ``xi`` only (the injection gain).

        Returns
        -------
        ndarray, shape (2N, r + k + 1)

        """
        rk = self.phase[:, None] * k
        m = np.empty((self._input_w.shape[0], k.shape[1] + self._input_w.shape[1]))
        m[0::2, :k.shape[1]] = rk.real
        m[1::2, :k.shape[1]] = rk.imag
        m[:, k.shape[1]:] = self._input_w
        return m

    def advance(self, w, u=None):
        """
        Advance ``w = xi + i eta`` in place by `tau` with input `u` held.

        The same map as `apply` (up to rounding), on the complex form.

        Parameters
        ----------
        w : ndarray of complex128, shape (N,), C-contiguous
            ``xi + i eta``; modified in place.
        u : ndarray, shape (k + 1,), optional
            Input held over the step; ``None`` means zero.

        """
        np.multiply(w, self.phase, out=w)
        if u is not None:
            flat = w.view(np.float64)
            flat += np.dot(self._input_w, u)


class StepCache:
    """
    Objects by step length (s), built on first use: the one step-length cache.

    An observer meets the nominal step on every sample and a few other step
    lengths (gaps, late samples) now and then; each distinct ``tau`` is built
    once.  When more than `limit` are held (stamps that jitter), the cache is
    emptied and refills.  `seen_before` tells a step length met for the first
    time (jittered stamps give a new one per sample: the caller may then apply
    it without building anything) from one that comes back (worth caching).

    Parameters
    ----------
    build : callable
        ``build(tau)`` returns the object for step `tau`.
    limit : int
        Most step lengths kept.

    """

    def __init__(self, build, limit=64):
        self.build, self.limit = build, limit
        self._items = {}
        self._seen_once = {}

    def get(self, tau):
        """Return the object for `tau` if it is cached, else None."""
        return self._items.get(tau)

    def __call__(self, tau):
        """Return the object for `tau`, building and caching it on first use."""
        item = self._items.get(tau)
        if item is None:
            if len(self._items) > self.limit:
                self._items.clear()
            item = self._items[tau] = self.build(tau)
        return item

    def put(self, tau, item):
        """Cache `item` for `tau` (the nominal step, built by the owner)."""
        if len(self._items) > self.limit:
            self._items.clear()
        self._items[tau] = item

    def clear(self):
        """Forget every cached object."""
        self._items.clear()
        self._seen_once.clear()

    def seen_before(self, tau):
        """
        Tell whether `tau` was asked about before (and forget it then); remember it if not.

        At most ``4 * limit`` first-time step lengths are remembered.
        """
        if self._seen_once.pop(tau, None) is not None:
            return True
        if len(self._seen_once) > 4 * self.limit:
            self._seen_once.clear()
        self._seen_once[tau] = True
        return False


class FlowCache(StepCache):
    """
    `ModalFlow` objects by step length, built on first use (a `StepCache`).

    Parameters
    ----------
    omega, b1 : ndarray
        As in `ModalFlow`.
    limit : int
        Most step lengths kept.

    """

    def __init__(self, omega, b1, limit=64):
        self.omega, self.b1 = omega, b1
        super().__init__(lambda tau: ModalFlow(omega, b1, tau), limit)


def advance_once(w, omega, b1, tau, u=None):
    """
    Advance ``w = xi + i eta`` in place by `tau`, keeping nothing for later.

    The map of `ModalFlow.advance` (up to rounding) for a step length used
    once, such as the gap between two sensor stamps that jitter: a few
    vectorised calls on length-N vectors instead of building a `ModalFlow`
    (which precomputes the ``N x (k + 1)`` input response for reuse).

    Parameters
    ----------
    w : ndarray of complex128, shape (N,)
        Modified in place.
    omega, b1, tau
        As in `ModalFlow`.
    u : ndarray, shape (k + 1,), optional
        Input held over the step; ``None`` means zero.

    """
    theta = omega * tau
    phase = np.exp(-1j * theta)            # cos(theta) - i sin(theta)
    np.multiply(w, phase, out=w)
    if u is not None:
        bu = np.dot(b1, u) / omega
        half = np.sin(0.5 * theta)
        w.real += 2.0 * half * half * bu    # (1 - cos) / omega B1 u, without cancellation
        w.imag -= phase.imag * bu           # sin / omega B1 u
