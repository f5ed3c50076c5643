"""Undo rosbag2's zstd compression: of a whole storage file, or of each message."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import zstandard

from hydro_bag.bagerrors import reason
from hydro_bag.bagrecords import BagMessage
from hydro_common.errors import CorruptBagError

__all__ = ["decompress_file", "decompress_messages"]


def decompress_file(path: Path, tmp: Path, label: str) -> Path:
    """``path`` (a zstd-compressed storage file, as rosbag2's file compression writes it) decompressed into ``tmp``.

    Args:
        path: The compressed storage file (``*.mcap.zstd``, ``*.db3.zstd``).
        tmp: The folder the decompressed copy is written to.
        label: The bag, as error messages name it.

    Raises:
        CorruptBagError: The file is not zstd, or it ends inside its frame.
    """
    out = tmp / path.name.removesuffix(".zstd")
    try:
        with path.open("rb") as src, out.open("wb") as dst:
            dobj = zstandard.ZstdDecompressor().decompressobj()
            while chunk := src.read(1 << 20):
                dst.write(dobj.decompress(chunk))
    except (zstandard.ZstdError, OSError) as exc:
        raise CorruptBagError(label, f"{path.name} does not decompress as zstd: {reason(exc)}") from exc
    if not dobj.eof:
        raise CorruptBagError(label, f"{path.name} does not decompress as zstd: it ends inside its zstd frame "
                                     "(cut short)")
    return out


def decompress_messages(messages: Iterator[BagMessage], label: str, fmt: str) -> Iterator[BagMessage]:
    """``messages`` with their data decompressed, one zstd frame each (``compression_mode: message``).

    Args:
        messages: The messages as the storage file holds them.
        label: The bag, as error messages name it.
        fmt: The metadata's ``compression_format``, as error messages name it.

    Raises:
        CorruptBagError: A message does not decompress.
    """
    dctx = zstandard.ZstdDecompressor()
    for msg in messages:
        try:
            data = dctx.decompressobj().decompress(msg.data)  # one frame per message
        except zstandard.ZstdError as exc:
            raise CorruptBagError(label, f"{msg.topic}: a message at bag time {msg.timestamp} ns does "
                                         f"not decompress ({fmt}): {exc}") from exc
        yield msg._replace(data=data)
