"""A typed front for numba's ``njit``: the compiled kernels keep their Python signatures.

numba ships no type hints, so ``@numba.njit`` would erase the signature of every kernel for the type
checker. :func:`compiled` is ``njit(cache=True)`` (machine code cached in ``__pycache__`` so later
processes skip compilation) with the decorated function's own signature.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar, cast

from numba import njit

F = TypeVar("F", bound=Callable[..., Any])


def compiled(fn: F) -> F:
    """``numba.njit(cache=True)(fn)``, typed as ``fn``."""
    return cast(F, njit(cache=True)(fn))
