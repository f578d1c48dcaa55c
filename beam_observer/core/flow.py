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

With modal damping ``2 zeta omega_j`` on every mode (``beam.damping_ratio``
for the observer's model, ``plant.damping_ratio`` for the simulated plant)
the exact flow is `DampedFlow`, the one implementation both use: per mode a
real 2 x 2 map, in complex form ``w_j <- a_j w_j + b_j conj(w_j)`` (``b_j =
0`` without damping).  `flow_for` picks `ModalFlow` at ``zeta = 0`` (the
lossless code path, bit for bit) and `DampedFlow` otherwise.
"""

from beam_observer.core.errors import ParameterError
import numpy as np


class ModalFlow:
    """
    Precomputed exact flow ``exp(A tau)`` (and its input response) for one `tau`.

    The lossless flow (``zeta = 0``); `DampedFlow` is the damped one with the
    same interface.  `conj` is None here: the complex form is one product
    by `phase`.

    Parameters
    ----------
    omega : ndarray, shape (N,)
        Modal frequencies (rad/s).
    b1 : ndarray, shape (N, k + 1)
        Input matrix ``B1``.
    tau : float
        Step length (s), ``>= 0``.

    """

    conj = None             # DampedFlow: b of w <- a w + b conj(w)
    damping_ratio = 0.0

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

    def blocks(self):
        """``(m11, m12, m21, m22)``: the 2 x 2 map of each mode on ``(xi_j, eta_j)``."""
        return self.cos, self.sin, -self.sin, self.cos

    def matrix(self):
        """
        Return ``exp(A tau)`` dense, shape (2N, 2N), ordered ``(xi, eta)``, and ``[G_xi; G_eta]``.

        ``G`` (shape (2N, k + 1)) is the zero-order-hold input response.
        """
        m11, m12, m21, m22 = self.blocks()
        n = m11.size
        phi = np.zeros((2 * n, 2 * n))
        idx = np.arange(n)
        phi[idx, idx] = m11
        phi[idx, n + idx] = m12
        phi[n + idx, idx] = m21
        phi[n + idx, n + idx] = m22
        return phi, np.vstack([self.input_xi, self.input_eta])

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

    def rotate(self, w):
        """``w <- phase w`` in place: the free flow on the complex form."""
        np.multiply(w, self.phase, out=w)


class DampedFlow(ModalFlow):
    """
    Exact flow of ``linsys`` with modal damping ``2 zeta omega_j`` over a step, input held.

    Each mode obeys ``q_j'' + 2 zeta omega_j q_j' + omega_j^2 q_j = (B1 u)_j``,
    i.e. with ``xi_j = omega_j q_j``, ``eta_j = q_j'``::

        xi_j'  = omega_j eta_j
        eta_j' = -omega_j xi_j - 2 zeta omega_j eta_j + (B1 u)_j

    With ``s = zeta w``, ``wd = w sqrt(1 - zeta^2)`` (``w = omega_j``) the
    step is ``exp(A_j tau) = exp(-s tau) (cos(wd tau) I + sin(wd tau) / wd
    (A_j + s I))`` and the held-input response ``A_j^-1 (exp(A_j tau) - I)
    (0, 1)^T (B1 u)_j``.  The free energy ``(xi_j^2 + eta_j^2) / 2`` decays
    as ``exp(-2 zeta w t)`` (exactly so at whole damped periods ``2 pi /
    wd``).  ``0 <= zeta < 1`` (underdamped); ``zeta = 0`` is `ModalFlow`'s
    map (up to rounding: `flow_for` keeps `ModalFlow` itself then).

    The one damped flow of the package: the plant's (``plant.damping_ratio``,
    `beam_observer.core.plant.ModalPlant`) and the observer's model's
    (``beam.damping_ratio``, `beam_observer.core.observer_base.ModalObserver`).
    In complex form ``w = xi + i eta`` the map is ``w <- a w + b conj(w)``
    with ``a = exp(-s tau) (cos(wd tau) - i w sin(wd tau) / wd)`` (`phase`)
    and ``b = exp(-s tau) s sin(wd tau) / wd`` (`conj`, real): `advance`,
    `rotate` and `step_matrix` are those of `ModalFlow` with that extra term.

    Parameters
    ----------
    omega, b1, tau
        As in `ModalFlow` (rad/s, ``B1``, s).
    damping_ratio : float
        ``zeta``.

    """

    def __init__(self, omega, b1, tau, damping_ratio):
        self.tau = float(tau)
        w = np.asarray(omega, dtype=float)
        zeta = self.damping_ratio = float(damping_ratio)
        s = zeta * w
        wd = w * np.sqrt(1.0 - zeta * zeta)
        decay = np.exp(-s * tau)
        cos, sin_wd = np.cos(wd * tau), np.sin(wd * tau) / wd
        # exp(A tau) = decay (cos I + sin_wd (A + s I)), A + s I = [[s, w], [-w, -s]]
        self.m11 = decay * (cos + sin_wd * s)
        self.m12 = decay * sin_wd * w
        self.m21 = -decay * sin_wd * w
        self.m22 = decay * (cos - sin_wd * s)
        # A^-1 (exp(A tau) - I) (0, 1)^T with A^-1 = [[-2 zeta / w, -1 / w], [1 / w, 0]]
        g_xi = (-2.0 * zeta * self.m12 - (self.m22 - 1.0)) / w
        g_eta = self.m12 / w
        self.input_xi = g_xi[:, None] * b1
        self.input_eta = g_eta[:, None] * b1
        # complex form: w <- a w + b conj(w), a = ((m11 + m22) + i (m21 - m12)) / 2,
        # b = ((m11 - m22) + i (m21 + m12)) / 2 = decay sin_wd s (m21 = -m12)
        self.phase = decay * (cos - 1j * sin_wd * w)
        self.conj = decay * sin_wd * s
        self._tmp_w = np.empty(w.size, dtype=complex)
        self._input_w = np.empty((2 * w.size, self.input_xi.shape[1]))
        self._input_w[0::2] = self.input_xi
        self._input_w[1::2] = self.input_eta

    def blocks(self):
        """``(m11, m12, m21, m22)``: the 2 x 2 map of each mode on ``(xi_j, eta_j)``."""
        return self.m11, self.m12, self.m21, self.m22

    def rotate(self, w):
        """``w <- a w + b conj(w)`` in place: the free flow on the complex form."""
        tmp = self._tmp_w
        np.conjugate(w, out=tmp)
        tmp *= self.conj
        w *= self.phase
        w += tmp

    def advance(self, w, u=None):
        """Advance ``w = xi + i eta`` in place by `tau` with `u` held (`apply`'s map)."""
        self.rotate(w)
        if u is not None:
            flat = w.view(np.float64)
            flat += np.dot(self._input_w, u)

    def step_matrix(self, k):
        """
        Return ``M``: ``w.view(float) += M @ [d; u]`` adds ``R K d`` and the input response.

        As `ModalFlow.step_matrix` with the damped ``R``: a real `k` acts on
        ``xi``, the imaginary part of a complex one on ``eta``.
        """
        k = np.asarray(k)
        kr, ki = k.real, (k.imag if np.iscomplexobj(k) else np.zeros_like(k.real))
        r = k.shape[1]
        m = np.empty((self._input_w.shape[0], r + self._input_w.shape[1]))
        m[0::2, :r] = self.m11[:, None] * kr + self.m12[:, None] * ki
        m[1::2, :r] = self.m21[:, None] * kr + self.m22[:, None] * ki
        m[:, r:] = self._input_w
        return m

    def apply(self, xi, eta, u=None):
        """Advance ``(xi, eta)`` in place by the step with `u` held (None: zero)."""
        new_xi = self.m11 * xi + self.m12 * eta
        eta *= self.m22
        eta += self.m21 * xi
        xi[:] = new_xi
        if u is not None:
            xi += np.dot(self.input_xi, u)
            eta += np.dot(self.input_eta, u)


def check_damping_ratio(damping_ratio, name='plant.damping_ratio'):
    """
    Return `damping_ratio` as a float if ``0 <= zeta < 1``, else raise `ParameterError`.

    `name` is the parameter named in the refusal (``plant.damping_ratio`` for
    the plant, ``beam.damping_ratio`` for the observer's model).
    """
    try:
        zeta = float(damping_ratio)
    except (TypeError, ValueError):
        raise ParameterError(name, damping_ratio, '0 <= zeta < 1') from None
    if not (np.isfinite(zeta) and 0 <= zeta < 1):
        raise ParameterError(name, damping_ratio, '0 <= zeta < 1')
    return zeta


def flow_for(omega, b1, tau, damping_ratio=0.0):
    """
    Return the exact flow over `tau`: `ModalFlow` at ``damping_ratio == 0``, else `DampedFlow`.

    Parameters
    ----------
    omega, b1, tau
        As in `ModalFlow`.
    damping_ratio : float
        ``zeta``, ``0 <= zeta < 1`` (checked by the caller).

    """
    if damping_ratio == 0:
        return ModalFlow(omega, b1, tau)
    return DampedFlow(omega, b1, tau, damping_ratio)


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
    damping_ratio : float
        ``zeta`` of the model (`flow_for`): `DampedFlow` objects when ``> 0``.

    """

    def __init__(self, omega, b1, limit=64, damping_ratio=0.0):
        self.omega, self.b1, self.damping_ratio = omega, b1, damping_ratio
        super().__init__(lambda tau: flow_for(omega, b1, tau, damping_ratio), limit)


def advance_once(w, omega, b1, tau, u=None, damping_ratio=0.0):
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
    damping_ratio : float
        ``zeta > 0``: the damped map of `DampedFlow` (built for the one step).

    """
    if damping_ratio != 0:
        DampedFlow(omega, b1, tau, damping_ratio).advance(w, u)
        return
    theta = omega * tau
    phase = np.exp(-1j * theta)            # cos(theta) - i sin(theta)
    np.multiply(w, phase, out=w)
    if u is not None:
        bu = np.dot(b1, u) / omega
        half = np.sin(0.5 * theta)
        w.real += 2.0 * half * half * bu    # (1 - cos) / omega B1 u, without cancellation
        w.imag -= phase.imag * bu           # sin / omega B1 u
