"""The errors of the storage libraries a bag reader turns into a :class:`CorruptBagError`."""

from __future__ import annotations

import sqlite3
import struct

import zstandard
from mcap.exceptions import McapError
from rosbags.rosbag2 import ReaderError

__all__ = ["LIBRARY_ERRORS", "reason"]

#: Errors the storage libraries raise on a malformed file (turned into a
#: :class:`~hydro_common.errors.CorruptBagError`).
LIBRARY_ERRORS: tuple[type[BaseException], ...] = (
    McapError, ReaderError, OSError, EOFError, KeyError, ValueError, IndexError, TypeError, struct.error,
    UnicodeDecodeError, zstandard.ZstdError, sqlite3.Error, MemoryError)


def reason(exc: BaseException) -> str:
    """What went wrong, in a few words, for an error message: the exception's text, or its class name.

    Args:
        exc: The exception a library raised.
    """
    text = str(exc.args[0]) if exc.args and str(exc.args[0]) else type(exc).__name__
    return text.rstrip(".")
