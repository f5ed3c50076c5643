"""The discrete algebraic Riccati equation of the state filter's gain, by the doubling algorithm."""

from __future__ import annotations

import numpy as np

#: Doubling steps at most: each squares the convergence factor, so 60 cover any stable filter.
MAX_DOUBLINGS = 60


class RiccatiError(ValueError):
    """The doubling algorithm did not converge (the filter's model is not detectable)."""


def solve_dare(a: np.ndarray, b: np.ndarray, q: np.ndarray, r: np.ndarray, tol: float = 1e-13) -> np.ndarray:
    """The stabilising ``X = a' X a - a' X b (r + b' X b)^-1 b' X a + q``, as
    ``scipy.linalg.solve_discrete_are(a, b, q, r)`` gives it, without importing scipy (0.4 s of a
    simulation's start).

    The structured doubling algorithm (Chu, Fan, Lin and Wang, 2004): ``X`` is the limit of ``H``,
    each step doubling the horizon it covers.

    Args:
        a: ``(m, m)`` state matrix.
        b: ``(m, k)`` input matrix (for the filter: the readings' matrix transposed).
        q: ``(m, m)`` symmetric positive semi-definite state weight.
        r: ``(k, k)`` symmetric positive definite input weight.
        tol: relative change of ``H`` below which it has converged.

    Raises:
        RiccatiError: no convergence within :data:`MAX_DOUBLINGS` steps, or a diverging iteration.
    """
    A = np.array(a, dtype=float)
    G = b @ np.linalg.solve(r, b.T)
    H: np.ndarray = np.array(q, dtype=float)
    eye = np.eye(A.shape[0])
    with np.errstate(over="ignore", invalid="ignore"):  # a diverging equation is refused below
        for _ in range(MAX_DOUBLINGS):
            W = eye + G @ H
            WA = np.linalg.solve(W, A)  # W^-1 A
            WG = np.linalg.solve(W, G)  # W^-1 G
            H_next = H + A.T @ H @ WA
            G = G + A @ WG @ A.T
            A = A @ WA
            if not np.all(np.isfinite(H_next)):
                break
            done = np.max(np.abs(H_next - H)) <= tol * max(np.max(np.abs(H_next)), 1e-300)
            H = np.asarray(0.5 * (H_next + H_next.T))
            if done:
                return H
    raise RiccatiError("the state filter's Riccati equation has no stabilising solution (the doubling "
                       f"algorithm did not converge in {MAX_DOUBLINGS} steps)")
