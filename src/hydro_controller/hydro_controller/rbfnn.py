"""Gaussian radial-basis networks and their adaptive weights, eqs. (16)-(24).

Inputs are normalised before the Gaussian: each input coordinate ``x_k`` is divided by a range
``r_k``, so one width ``b`` (in normalised units) serves inputs of different units. Eqs. (18)-(19)
are read with the width meaning of docs/model.md §6: ``h_j = exp(-||x/r - c_j||^2 / (2 b^2))``, with the
centres ``c_j`` in normalised units.

The functions are compiled (numba) so the control law can call them from its compiled kernel;
:class:`GaussianLayer` and :class:`AdaptiveWeights` are the documented wrappers.
"""

from __future__ import annotations

import itertools
import math

import numpy as np

from hydro_model.jit import compiled


@compiled
def gaussian_activations(x: np.ndarray, x_dot: np.ndarray, centres: np.ndarray, ranges: np.ndarray, inv_2b2: float
                         ) -> tuple[np.ndarray, np.ndarray]:  # pragma: no cover - compiled
    """Eqs. (18)/(19) for every joint: ``h`` ``(n, H)`` and ``dh/dt = (dh/dx) x_dot``.

    ``x``, ``x_dot``, ``ranges``: ``(n, d)``; ``centres``: ``(H, d)``.
    """
    n, d = x.shape
    H = centres.shape[0]
    h = np.empty((n, H))
    h_dot = np.empty((n, H))
    for i in range(n):
        for j in range(H):
            s = 0.0
            sd = 0.0
            for k in range(d):
                diff = x[i, k] / ranges[i, k] - centres[j, k]
                s += diff * diff
                sd += diff * x_dot[i, k] / ranges[i, k]
            h[i, j], h_dot[i, j] = gaussian_node(s, sd, inv_2b2)
    return h, h_dot


@compiled
def gaussian_node(s: float, sd: float, inv_2b2: float) -> tuple[float, float]:  # pragma: no cover - compiled
    """One node of eqs. (18)/(19) from ``s = ||x/r - c||^2`` and ``sd = (x/r - c) . (x_dot / r)``: ``h``
    and its rate."""
    h = math.exp(-inv_2b2 * s)
    # d/dt exp(-|diff|^2 / (2 b^2)) = -h (diff . x_dot / r) / b^2
    return h, -h * 2.0 * inv_2b2 * sd


@compiled
def adaptive_rate(W: np.ndarray, tau: np.ndarray, gamma: np.ndarray, bound: np.ndarray, rate_bound: np.ndarray
                  ) -> np.ndarray:  # pragma: no cover - compiled
    """Eq. (23): ``W_dot = sat_M(Proj_W(Gamma tau))`` per joint (definitions in docs/model.md §6).

    ``Proj`` zeroes a component that would push a weight sitting on its bound ``+-bound``
    further out; ``sat_M`` scales a joint's whole rate vector down to norm ``rate_bound``.
    """
    n, H = W.shape
    r = np.empty((n, H))
    for i in range(n):
        norm2 = 0.0
        for j in range(H):
            rij = projected_rate(W[i, j], gamma[i] * tau[i, j], bound[i])
            r[i, j] = rij
            norm2 += rij * rij
        norm = math.sqrt(norm2)
        if norm > rate_bound[i]:
            scale = rate_bound[i] / norm
            for j in range(H):
                r[i, j] *= scale
    return r


@compiled
def projected_rate(w: float, rate: float, bound: float) -> float:  # pragma: no cover - compiled
    """``Proj`` of eq. (23) for one weight ``w``: its ``rate`` zeroed where it would push a weight on its
    bound ``+-bound`` further out."""
    if (w >= bound and rate > 0.0) or (w <= -bound and rate < 0.0):
        return 0.0
    return rate


@compiled
def advanced_weight(w: float, w_dot: float, dt: float, bound: float) -> float:  # pragma: no cover - compiled
    """One weight after ``dt`` [s] (explicit Euler), clipped to the projection box ``+-bound``."""
    return min(max(w + dt * w_dot, -bound), bound)


@compiled
def integrate_weights(W: np.ndarray, W_dot: np.ndarray, dt: float, bound: np.ndarray) -> None:  # pragma: no cover
    """``W += dt W_dot`` in place (explicit Euler), clipped to the projection box."""
    n, H = W.shape
    for i in range(n):
        for j in range(H):
            W[i, j] = advanced_weight(W[i, j], W_dot[i, j], dt, bound[i])


def grid_centres(levels: list[int], dims_offset: int = 0) -> np.ndarray:
    """Centres on a regular grid in ``[-1, 1]^d`` with ``levels[k]`` points along axis ``k``.

    ``dims_offset`` prepends that many zero coordinates: for the constant 1 of ``chi``, whose
    normalised difference to a centre coordinate of 1 is always zero (the range is set to 1 and
    the centre coordinate to 1 by :class:`GaussianLayer`).
    """
    axes = [np.linspace(-1.0, 1.0, m) if m > 1 else np.zeros(1) for m in levels]
    pts = np.array(list(itertools.product(*axes)), dtype=float)
    if dims_offset:
        pts = np.hstack([np.ones((pts.shape[0], dims_offset)), pts])
    return pts


class GaussianLayer:
    """One network per joint with shared normalised centres ``(H, d)`` and per-joint input
    ranges ``(n, d)`` in input units; ``width`` is ``b`` in normalised units."""

    def __init__(self, centres: np.ndarray, ranges: np.ndarray, width: float) -> None:
        self.centres = np.ascontiguousarray(centres, dtype=float)
        self.ranges = np.ascontiguousarray(ranges, dtype=float)
        self.width = float(width)
        self.inv_2b2 = 1.0 / (2.0 * width * width)

    @property
    def nodes(self) -> int:
        return int(self.centres.shape[0])

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """Activations ``(n, H)`` for inputs ``(n, d)``."""
        x = np.ascontiguousarray(x, dtype=float)
        return gaussian_activations(x, np.zeros_like(x), self.centres, self.ranges, self.inv_2b2)[0]

    def with_rate(self, x: np.ndarray, x_dot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Activations and their time derivative for input rates ``x_dot``, both ``(n, H)``."""
        return gaussian_activations(np.ascontiguousarray(x, dtype=float), np.ascontiguousarray(x_dot, dtype=float),
                                    self.centres, self.ranges, self.inv_2b2)


class AdaptiveWeights:
    """Weights ``W`` ``(n, H)`` adapted by eqs. (23)-(24), starting at zero."""

    def __init__(self, n: int, nodes: int, gamma: np.ndarray, bound: np.ndarray, rate_bound: np.ndarray
                 ) -> None:
        self.W = np.zeros((n, nodes))
        self.gamma = np.asarray(gamma, dtype=float)
        self.bound = np.asarray(bound, dtype=float)
        self.rate_bound = np.asarray(rate_bound, dtype=float)

    def rate(self, tau: np.ndarray) -> np.ndarray:
        """``W_dot`` for the adaptive function ``tau`` ``(n, H)`` (eq. 24: ``h z``)."""
        return adaptive_rate(self.W, np.ascontiguousarray(tau, dtype=float), self.gamma, self.bound, self.rate_bound)

    def integrate(self, w_dot: np.ndarray, dt: float) -> None:
        """``W += dt W_dot``, clipped to the box."""
        integrate_weights(self.W, np.ascontiguousarray(w_dot, dtype=float), float(dt), self.bound)

    def estimate(self, h: np.ndarray) -> np.ndarray:
        """Eqs. (21)/(22): ``W_i^T h_i`` per joint."""
        estimate: np.ndarray = np.einsum("nh,nh->n", self.W, h)
        return estimate

    def norms(self) -> np.ndarray:
        """Euclidean norm of each joint's weight vector."""
        norms: np.ndarray = np.sqrt(np.einsum("nh,nh->n", self.W, self.W))
        return norms
