"""The state filter's Riccati solver against scipy's, and its refusal of an equation without solution."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import solve_discrete_are

from hydro_controller.riccati import RiccatiError, solve_dare


@pytest.mark.parametrize("m,k,seed", [(4, 2, 0), (10, 3, 1), (18, 12, 2)])
def test_the_doubling_algorithm_gives_scipys_solution(m: int, k: int, seed: int) -> None:
    """Random (mostly unstable) systems: the same stabilising solution to 1e-10, symmetric."""
    rng = np.random.default_rng(seed)
    a, b = rng.normal(size=(m, m)), rng.normal(size=(m, k))
    q = np.diag(rng.uniform(0.1, 2.0, m))
    r = np.diag(rng.uniform(0.5, 2.0, k))
    expected = solve_discrete_are(a, b, q, r)
    x = solve_dare(a, b, q, r)
    assert np.max(np.abs(x - expected)) <= 1e-10 * np.max(np.abs(expected))
    assert np.array_equal(x, x.T)


def test_an_undetectable_unstable_mode_is_refused() -> None:
    """An unstable mode no input reaches has no stabilising solution: one error, no wrong gain."""
    a = np.diag([2.0, 0.5])
    b = np.array([[0.0], [1.0]])
    with pytest.raises(RiccatiError, match="no stabilising solution"):
        solve_dare(a, b, np.eye(2), np.eye(1))
