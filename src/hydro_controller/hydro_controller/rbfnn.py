"""Gaussian radial-basis networks and their adaptive weights, eqs. (16)-(24).

Inputs are normalised before the Gaussian: each input coordinate ``x_k`` is divided by a range
``r_k``, so one width ``b`` (in normalised units) serves inputs of different units. Eqs. (18)-(19)
are read with the width meaning of NOTES.md: ``h_j = exp(-||(x - c_j)/r||^2 / (2 b^2))``.
"""

from __future__ import annotations

import itertools

import numpy as np


class GaussianLayer:
    """``h(x)`` for every joint at once: inputs ``(n, d)``, centres ``(H, d)`` normalised,
    ranges ``(n, d)`` in input units; output ``(n, H)``."""

    def __init__(self, centres: np.ndarray, ranges: np.ndarray, width: float) -> None:
        self.centres = np.asarray(centres, dtype=float)
        self.ranges = np.asarray(ranges, dtype=float)
        self.inv_2b2 = 1.0 / (2.0 * width * width)
        self.inv_b2 = 1.0 / (width * width)

    @property
    def nodes(self) -> int:
        return self.centres.shape[0]

    def _diff(self, x: np.ndarray) -> np.ndarray:
        return (x / self.ranges)[:, None, :] - self.centres[None, :, :]  # (n, H, d)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """Eqs. (18)/(19): activations ``(n, H)``."""
        d = self._diff(x)
        return np.exp(-self.inv_2b2 * np.einsum("nhd,nhd->nh", d, d))

    def with_rate(self, x: np.ndarray, x_dot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Activations and their time derivative ``dh/dt = (dh/dx) x_dot``, both ``(n, H)``."""
        d = self._diff(x)
        h = np.exp(-self.inv_2b2 * np.einsum("nhd,nhd->nh", d, d))
        # d/dt of -|d|^2/(2b^2) = -(d . x_dot/r)/b^2
        h_dot = -h * self.inv_b2 * np.einsum("nhd,nd->nh", d, x_dot / self.ranges)
        return h, h_dot


def grid_centres(levels: list[int], dims_offset: int = 0) -> np.ndarray:
    """Centres on a regular grid in ``[-1, 1]^d`` with ``levels[k]`` points along axis ``k``.

    ``dims_offset`` prepends that many zero coordinates (for constant inputs such as the 1 of
    ``chi``, whose normalised difference is then always zero).
    """
    axes = [np.linspace(-1.0, 1.0, m) if m > 1 else np.zeros(1) for m in levels]
    pts = np.array(list(itertools.product(*axes)), dtype=float)
    if dims_offset:
        pts = np.hstack([np.zeros((pts.shape[0], dims_offset)), pts])
    return pts


class AdaptiveWeights:
    """Weights ``W`` ``(n, H)`` adapted by eq. (23): ``W_dot = sat_M(Proj_W(Gamma tau))``.

    ``Proj`` zeroes a component that would push a weight sitting on its bound ``+-bound`` further
    out; ``sat_M`` scales the whole rate vector of a joint down to norm ``rate_bound`` (NOTES.md).
    Integrated with explicit Euler at the control period.
    """

    def __init__(self, n: int, nodes: int, gamma: np.ndarray, bound: np.ndarray, rate_bound: np.ndarray
                 ) -> None:
        self.W = np.zeros((n, nodes))
        self.gamma = np.asarray(gamma, dtype=float)[:, None]
        self.bound = np.asarray(bound, dtype=float)[:, None]
        self.rate_bound = np.asarray(rate_bound, dtype=float)

    def rate(self, tau: np.ndarray) -> np.ndarray:
        """``W_dot`` for the adaptive function ``tau`` ``(n, H)`` (eq. 24)."""
        r = self.gamma * tau
        blocked = ((self.W >= self.bound) & (r > 0.0)) | ((self.W <= -self.bound) & (r < 0.0))
        r = np.where(blocked, 0.0, r)
        norm = np.sqrt(np.einsum("nh,nh->n", r, r))
        scale = np.where(norm > self.rate_bound, self.rate_bound / np.maximum(norm, 1e-300), 1.0)
        return r * scale[:, None]

    def integrate(self, w_dot: np.ndarray, dt: float) -> None:
        """``W += dt W_dot``, then clip to the box (the projection's invariant)."""
        self.W += dt * w_dot
        np.clip(self.W, -self.bound, self.bound, out=self.W)

    def estimate(self, h: np.ndarray) -> np.ndarray:
        """Eqs. (21)/(22): ``W_i^T h_i`` per joint."""
        return np.einsum("nh,nh->n", self.W, h)

    def norms(self) -> np.ndarray:
        """Euclidean norm of each joint's weight vector."""
        return np.sqrt(np.einsum("nh,nh->n", self.W, self.W))
