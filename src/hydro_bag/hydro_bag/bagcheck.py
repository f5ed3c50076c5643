"""Checksums of a bag's storage files: MCAP chunk and data-section CRCs, sqlite3's integrity check."""

from __future__ import annotations

import sqlite3
import struct
from dataclasses import dataclass
from pathlib import Path

import zstandard
from mcap.exceptions import EndOfFile, McapError
from mcap.records import Chunk
from mcap.stream_reader import CRCValidationError, StreamReader, breakup_chunk

from hydro_bag.bagio import Bag


@dataclass(frozen=True)
class FileCheck:
    """What verifying one storage file found: ``ok`` True (every checksum matched), False (one did
    not: ``detail`` says where), or None (the file carries none that can be checked)."""

    path: str
    ok: bool | None
    detail: str


def _mcap(path: Path) -> tuple[bool | None, str]:
    chunks = 0
    with path.open("rb") as f:
        reader = StreamReader(f, emit_chunks=True, validate_crcs=True)
        try:
            for record in reader.records:
                if isinstance(record, Chunk):
                    chunks += 1
                    breakup_chunk(record, validate_crc=True)
        except CRCValidationError as exc:
            return False, (f"{exc} (chunk {chunks}, near byte {f.tell()}): the file is damaged; "
                           "copy it again from its source")
        except EndOfFile:
            return True, f"{chunks} chunks verified, up to where the file was cut short"
        except (McapError, zstandard.ZstdError, struct.error, ValueError) as exc:
            return False, (f"unreadable near byte {f.tell()}, after {chunks} chunks ({type(exc).__name__}: {exc}): "
                           "the file is damaged; copy it again from its source")
    return True, f"{chunks} chunks and the data section verified"


def _sqlite(path: Path) -> tuple[bool | None, str]:
    try:
        with sqlite3.connect(f"file:{path}?mode=ro", uri=True) as db:
            result = [row[0] for row in db.execute("PRAGMA quick_check")]
    except sqlite3.Error as exc:
        return False, f"sqlite3 cannot check it: {exc}"
    if result == ["ok"]:
        return True, "sqlite3 quick_check: ok (the storage has no checksums)"
    return False, f"sqlite3 quick_check: {'; '.join(result[:3])}"


def verify(bag: Bag) -> list[FileCheck]:
    """Check every storage file of the open ``bag``."""
    checks = []
    for f in bag.files:
        path = bag.path / f.path if bag.path.is_dir() else bag.path
        if path.suffix == ".mcap":
            ok, detail = _mcap(path)
        elif path.suffix == ".db3":
            ok, detail = _sqlite(path)
        else:
            ok, detail = None, f"not verified: a {path.suffix or 'plain'} file (its codec checks it as it is read)"
        checks.append(FileCheck(f.path, ok, detail))
    return checks
