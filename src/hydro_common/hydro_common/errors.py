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


class OutputExistsError(HydroError, FileExistsError):
    """A tool was asked to write where something already is, without permission to replace it.

    ``path`` is the existing file or folder; ``hint`` names the option that allows replacing it.
    """

    def __init__(self, path: str, hint: str) -> None:
        super().__init__(f"{path} exists already and is not empty; not overwriting ({hint})")
        self.path = path
        self.hint = hint


class BagError(HydroError):
    """A rosbag2 bag cannot be written or read as asked. ``path`` is the bag (folder or file)."""

    def __init__(self, path: str, message: str) -> None:
        super().__init__(f"{path}: {message}")
        self.path = path
        self.message = message


class BagExistsError(BagError, FileExistsError):
    """The output bag exists already and overwriting it was not requested (or it is not a bag)."""


class CorruptBagError(BagError):
    """A bag's files are not a readable rosbag2 bag: bad magic, bad records, unreadable metadata."""


class TruncatedBagError(BagError):
    """A bag was cut short (its recorder did not finalise it) and holds no complete chunk to read."""


class MissingTopicsError(BagError):
    """A bag lacks topics a tool needs. ``missing`` lists them; ``available`` lists the bag's topics."""

    def __init__(self, path: str, missing: list[str], available: list[str]) -> None:
        have = ", ".join(available) if available else "none"
        super().__init__(path, f"missing topic(s) {', '.join(missing)} (the bag has: {have})")
        self.missing = list(missing)
        self.available = list(available)


class UnknownMessageTypeError(HydroError):
    """No installed Python package provides a message type. ``msgtype`` is its name."""

    def __init__(self, msgtype: str, reason: str) -> None:
        super().__init__(f"message type {msgtype}: {reason}")
        self.msgtype = msgtype


class TruncatedBagWarning(UserWarning):
    """A bag was cut short; it is read up to its last complete chunk (or commit)."""


class MessageError(HydroError):
    """A received ROS message is malformed (wrong joint names or lengths, NaN or inf, off-grid stamp).

    ``reason`` is a short key the drop counters group by (``names``, ``length``, ``non_finite``, ...).
    """

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(f"{reason}: {message}")
        self.reason = reason
        self.message = message


class StackError(HydroError):
    """The node stack could not start, a node process failed, or the run stalled."""
