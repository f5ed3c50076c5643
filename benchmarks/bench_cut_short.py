"""Reading an MCAP file cut short: in place with StreamReader, or repaired by appending its summary.

Run: ``.venv/bin/python benchmarks/bench_cut_short.py [--size-mb 20] [--repeats 3]``.

A bag of ``--size-mb`` MB of the stack's lockstep messages is written with
:class:`~hydro_bag.recorder.BagRecorder` (1 MiB chunks), then cut at 90 % of its length, as a
killed recorder leaves it (no summary, no footer, the last chunk partial). Two ways to read it:

1. **StreamReader** (what :mod:`hydro_bag.mcapscan` does): scan the records once for channels and
   counts, then read them again and yield every message.
2. **Repair by appending**: copy the file, scan it (mcap StreamReader, chunk records whole), cut
   the partial record, append a data-end record, a summary (schemas, channels, statistics, one
   chunk index per chunk) and a footer; then read every message with the ``mcap`` library's
   seeking reader, or with rosbags' storage-level reader (what the tools use for a finalised
   file), as for any finalised file.

Prints the median wall time of each (and of the repaired file's second read, which a repair
would make cheap), in the same run.
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

from mcap.data_stream import RecordBuilder
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, ChunkIndex, DataEnd, Footer, MessageIndex, Schema, Statistics
from mcap.stream_reader import StreamReader, breakup_chunk
from rosbags.rosbag2.storage_mcap import McapReader

from hydro_bag.mcapscan import MAGIC, iter_messages, scan_mcap
from hydro_bag.recorder import BagRecorder

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_recorder import MB, step_messages


def write_cut_bag(folder: Path, size_mb: float) -> Path:
    """A bag of ``size_mb`` of lockstep messages whose MCAP file is cut at 90 %; return the file."""
    cycle = step_messages()
    per_cycle = sum(len(d) for _, _, d in cycle)
    bag = folder / "cut"
    with BagRecorder(bag, flush_interval=None) as rec:
        for topic, msgtype, _ in cycle:
            if not rec.has_topic(topic):
                rec.add_topic(topic, msgtype)
        ns = 0
        for _ in range(int(size_mb * MB / per_cycle) + 1):
            for topic, _, data in cycle:
                rec.write(topic, ns, data)
                ns += 166_667
    mcap = bag / "cut_0.mcap"
    os.truncate(mcap, int(mcap.stat().st_size * 0.9))
    return mcap


def read_in_place(path: Path) -> int:
    """StreamReader: scan, then every message."""
    scan = scan_mcap(path)
    return sum(1 for _ in iter_messages(scan))


def repair(src: Path, dst: Path) -> None:
    """Copy ``src`` to ``dst`` up to its last complete record and append a summary and footer."""
    shutil.copyfile(src, dst)
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    indexes: list[ChunkIndex] = []
    counts: dict[int, int] = {}
    start, end, messages = None, 0, 0
    good = len(MAGIC)
    with dst.open("rb") as f:
        pos = len(MAGIC)
        try:
            for record in StreamReader(f, emit_chunks=True).records:
                here = f.tell()
                if isinstance(record, Chunk):
                    for inner in breakup_chunk(record):
                        if isinstance(inner, Schema):
                            schemas[inner.id] = inner
                        elif isinstance(inner, Channel):
                            channels[inner.id] = inner
                        elif hasattr(inner, "log_time"):
                            counts[inner.channel_id] = counts.get(inner.channel_id, 0) + 1
                            messages += 1
                    indexes.append(ChunkIndex(
                        message_start_time=record.message_start_time, message_end_time=record.message_end_time,
                        chunk_start_offset=pos, chunk_length=here - pos, message_index_offsets={},
                        message_index_length=0, compression=record.compression, compressed_size=len(record.data),
                        uncompressed_size=record.uncompressed_size))
                    start = record.message_start_time if start is None else min(start, record.message_start_time)
                    end = max(end, record.message_end_time)
                elif isinstance(record, MessageIndex) and indexes:
                    last = indexes[-1]
                    last.message_index_offsets[record.channel_id] = pos
                    last.message_index_length = here - (last.chunk_start_offset + last.chunk_length)
                pos = good = here
        except (McapError, ValueError):
            pass
    with dst.open("r+b") as f:
        f.truncate(good)
        f.seek(good)
        b = RecordBuilder()
        DataEnd(data_section_crc=0).write(b)
        summary_start = good + b.count
        for s in schemas.values():
            s.write(b)
        for c in channels.values():
            c.write(b)
        Statistics(attachment_count=0, channel_count=len(channels), channel_message_counts=counts,
                   chunk_count=len(indexes), message_count=messages, message_end_time=end,
                   message_start_time=start or 0, metadata_count=0, schema_count=len(schemas)).write(b)
        for index in indexes:
            index.write(b)
        Footer(summary_start=summary_start, summary_offset_start=0, summary_crc=0).write(b)
        f.write(b.end())
        f.write(MAGIC)


def read_seeking(path: Path) -> int:
    """The mcap library's seeking reader, in log-time order."""
    with path.open("rb") as f:
        return sum(1 for _ in make_reader(f).iter_messages(log_time_order=True))


def read_rosbags(path: Path) -> int:
    """rosbags' storage-level MCAP reader (what :mod:`hydro_bag.bagio` uses for a finalised file)."""
    reader = McapReader(path)
    reader.open()
    try:
        return sum(1 for _ in reader.messages(reader.connections))
    finally:
        reader.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size-mb", type=float, default=20.0, help="bag size before the cut (default 20 MB)")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench-cut-") as tmp:
        folder = Path(tmp)
        cut = write_cut_bag(folder, args.size_mb)
        scan = scan_mcap(cut)
        print(f"== a {cut.stat().st_size / MB:.1f} MB MCAP file cut at 90 %: {scan.message_count} readable messages "
              f"({scan.stop_reason})")
        t_stream, t_repair, t_repaired_read, t_rosbags = [], [], [], []
        for i in range(args.repeats):
            t0 = time.perf_counter()
            n_stream = read_in_place(cut)
            t_stream.append(time.perf_counter() - t0)
            fixed = folder / f"repaired_{i}.mcap"
            t0 = time.perf_counter()
            repair(cut, fixed)
            t_repair.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            n_seek = read_seeking(fixed)
            t_repaired_read.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            n_rosbags = read_rosbags(fixed)
            t_rosbags.append(time.perf_counter() - t0)
            assert n_stream == n_seek == n_rosbags == scan.message_count, (n_stream, n_seek, n_rosbags)
        med = statistics.median
        print(f"  StreamReader, in place (scan + read every message): {med(t_stream):.3f} s")
        print(f"  repair (copy + scan + append the summary):          {med(t_repair):.3f} s")
        print(f"  repaired file, SeekingReader (read every message):  {med(t_repaired_read):.3f} s")
        print(f"  repaired file, rosbags' McapReader (every message): {med(t_rosbags):.3f} s")
        best = min(med(t_repaired_read), med(t_rosbags))
        print(f"  repair + the faster read:                           {med(t_repair) + best:.3f} s")
        print(f"  ratio (repair + read) / in place: {(med(t_repair) + best) / med(t_stream):.2f}")
        print(f"  load average: {' '.join(Path('/proc/loadavg').read_text().split()[:3])}")


if __name__ == "__main__":
    main()
