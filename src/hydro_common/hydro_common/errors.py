"""Exception classes of the hydro stack."""

from __future__ import annotations


class HydroError(Exception):
    """Base class of every error the hydro packages raise on purpose."""


class ConfigError(HydroError, ValueError):
    """A parameter is missing, of the wrong type or length, or out of range.

    ``key`` is the full dotted name of the offending parameter (``plant.hydraulics.bulk_modulus``).
    """

    def __init__(self, key: str, message: str) -> None:
        super().__init__(f"{key}: {message}")
        self.key = key
        self.message = message
