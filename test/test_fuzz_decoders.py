"""Property tests (hypothesis) of every hand-written decoder (CDR of the loop's topics, /clock), and the MCAP scan.

Random bytes, valid messages cut at every length, and every length prefix set to 2^31 (and its
neighbours): a decoder returns checked values or raises its own error class (``MessageError``,
``CorruptBagError``), nothing else, and allocates nothing beyond the size of its input
(``tracemalloc`` peak during one decode; issue 8, item 8).
"""

from __future__ import annotations

import struct
import tracemalloc
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from itertools import pairwise
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from rclpy.serialization import serialize_message

from hydro_bag.bagtime import clock_ns
from hydro_bag.mcapscan import iter_messages, scan_mcap
from hydro_bag.recorder import BagRecorder
from hydro_common.errors import BagError, MessageError
from hydro_ros.cdr import CommandCodec, JointStateCodec, ReferenceCodec, ReferencePoints, encode_clock
from hydro_ros.msgs import command_msg, joint_state, reference_msg, reference_points_msg

NAMES = ["joint1", "joint2", "joint3"]
N = len(NAMES)
#: what one decode may allocate besides its input: the decoded arrays and the reader's small objects
SLACK = 64 * 1024
HUGE = (2**31 - 1, 2**31, 2**31 + 1, 2**32 - 1)
FUZZ = settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])

JS = JointStateCodec(NAMES)
REF = ReferenceCodec(NAMES)
CMD = CommandCodec(NAMES)


def _values(seed: int) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    return [rng.normal(size=N) for _ in range(4)]


def _valid_messages() -> dict[str, tuple[Callable[[bytes], Any], bytes]]:
    """Each decoder with a valid message, from our encoders and from rclpy (other padding, frame_id)."""
    q, v, e, j = _values(1)
    framed = joint_state(NAMES, 123_000_000, q, v, e)
    framed.header.frame_id = "base_link"
    ref = reference_msg(NAMES, 5_000_000, q, v, e, j)
    ref.header.frame_id = "world"
    rows = [np.vstack([a, 2.0 * a, -a]) for a in (q, v, e, j)]  # three points
    offsets = [0, 1_000_000, 2_000_000]
    points = reference_points_msg(NAMES, 9_000_000, offsets, *rows)
    points.header.frame_id = "world"
    cmd = command_msg(NAMES, 7_000_000, np.clip(q, -1, 1))
    cmd.header.frame_id = "base_link"
    return {
        "joint_states": (JS.decode, JS.encode(123_000_000, q, v, e)),
        "joint_states_rclpy": (JS.decode, serialize_message(framed)),
        "reference": (REF.decode, REF.encode(5_000_000, q, v, e, j)),
        "reference_rclpy": (REF.decode, serialize_message(ref)),
        "reference_points": (REF.decode, REF.encode_points(9_000_000, offsets, *rows)),
        "reference_points_rclpy": (REF.decode, serialize_message(points)),
        "valve_command": (CMD.decode, CMD.encode(7_000_000, np.clip(q, -1, 1))),
        "valve_command_rclpy": (CMD.decode, _whole(CMD.decode, serialize_message(cmd))),
    }


def _whole(decode: Callable[[bytes], Any], data: bytes) -> bytes:
    """``data`` without what rclpy writes past the message's end (its buffer rounds up: up to 8 bytes,
    uninitialised, after a command's empty velocity and effort), checked to decode alike."""
    for cut in range(len(data) - 8, len(data) + 1):
        try:
            out = decode(data[:cut])
        except MessageError:
            continue
        assert repr(out) == repr(decode(data))
        return data[:cut]
    raise AssertionError("no prefix of the message decodes")


VALID = _valid_messages()


@contextmanager
def bounded_allocation(limit: int) -> Iterator[None]:
    """Fail if the peak of traced allocations inside the block exceeds ``limit`` bytes."""
    tracemalloc.start()
    try:
        yield
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak <= limit, f"allocated {peak} bytes (limit {limit})"


def _decode_checked(decode: Callable[[bytes], Any], data: bytes) -> Any:
    """Decode ``data``: a result with finite values of the right sizes, or ``MessageError``; nothing else."""
    with bounded_allocation(4 * len(data) + SLACK):
        try:
            out = decode(data)
        except MessageError as exc:
            assert exc.reason, exc
            return None
    if isinstance(out, ReferencePoints):  # (m, N) arrays at m strictly increasing stamps
        m = len(out.stamps_ns)
        assert 1 <= m <= REF.max_points and all(b > a for a, b in pairwise(out.stamps_ns))
        rows = [out.position, out.velocity, out.acceleration, out.jerk]
        assert all(a.shape == (m, N) and np.all(np.isfinite(a)) for a in rows)
        return out
    arrays = [out] if isinstance(out, np.ndarray) else [a for a in out if isinstance(a, np.ndarray)]
    assert arrays and all(a.shape == (N,) and np.all(np.isfinite(a)) for a in arrays)
    return out


def _u32_offsets(data: bytes) -> list[int]:
    """Every 4-aligned offset of the payload (where CDR puts lengths and counts)."""
    return list(range(4, len(data) - 3, 4))


@pytest.mark.parametrize("name", list(VALID))
def test_valid_messages_decode(name: str) -> None:
    decode, data = VALID[name]
    assert _decode_checked(decode, data) is not None


@pytest.mark.parametrize("name", list(VALID))
def test_truncated_at_every_length(name: str) -> None:
    decode, data = VALID[name]
    for cut in range(len(data)):
        assert _decode_checked(decode, data[:cut]) is None, cut


@pytest.mark.parametrize("name", list(VALID))
def test_length_prefixes_set_to_2_31(name: str) -> None:
    decode, data = VALID[name]
    for offset in _u32_offsets(data):
        for value in HUGE:
            mutated = bytearray(data)
            struct.pack_into("<I", mutated, offset, value)
            _decode_checked(decode, bytes(mutated))


@pytest.mark.parametrize("name", list(VALID))
@FUZZ
@given(data=st.data())
def test_random_mutations(name: str, data: st.DataObject) -> None:
    decode, valid = VALID[name]
    buf = bytearray(valid)
    for _ in range(data.draw(st.integers(1, 8))):
        i = data.draw(st.integers(0, len(buf) - 1))
        buf[i] = data.draw(st.integers(0, 255))
    cut = data.draw(st.integers(0, len(buf)))
    _decode_checked(decode, bytes(buf[:cut]))


@pytest.mark.parametrize("decode", [JS.decode, REF.decode, CMD.decode], ids=["joint_states", "reference", "command"])
@FUZZ
@given(payload=st.binary(max_size=600), header=st.sampled_from([b"\x00\x01\x00\x00", b"\x00\x03\x00\x00",
                                                               b"\x00\x00\x00\x00", b""]))
def test_random_bytes(decode: Callable[[bytes], Any], payload: bytes, header: bytes) -> None:
    _decode_checked(decode, header + payload)


@FUZZ
@given(payload=st.binary(max_size=64))
def test_clock_decoder(payload: bytes) -> None:
    with bounded_allocation(SLACK):
        value = clock_ns(payload)
    assert value is None or isinstance(value, int)
    assert clock_ns(encode_clock(1_234_567_890_123)) == 1_234_567_890_123


# -- MCAP (a bag cut short is read by our own scanner) ---------------------------------------------
@pytest.fixture(scope="module")
def mcap_bytes(tmp_path_factory: pytest.TempPathFactory) -> bytes:
    folder = tmp_path_factory.mktemp("bag") / "bag"
    q, v, e, _ = _values(2)
    with BagRecorder(folder, storage="mcap", flush_interval=None) as rec:
        rec.add_topic("/joint_states", "sensor_msgs/msg/JointState")
        rec.add_topic("/clock", "rosgraph_msgs/msg/Clock")
        for k in range(5):
            rec.write("/joint_states", k * 1_000_000, JS.encode(k * 1_000_000, q, v, e))
            rec.write("/clock", k * 1_000_000, encode_clock(k * 1_000_000))
    (path,) = folder.glob("*.mcap")
    return path.read_bytes()


#: The scanner reads records with the ``mcap`` library, whose buffered reads of a corrupt string
#: length take up to 8 MiB at once (measured); bounded, and not growing with the corrupt length.
MCAP_READ_BUFFER = 16 * 2**20


def _scan_checked(path: Path, data: bytes) -> int:
    """Scan and read ``data`` as an MCAP file: messages read, or a ``BagError``; bounded allocation."""
    path.write_bytes(data)
    with bounded_allocation(4 * len(data) + MCAP_READ_BUFFER):
        try:
            scan = scan_mcap(path)
            return sum(1 for _ in iter_messages(scan))
        except BagError:
            return -1


def test_mcap_valid_then_every_cut(tmp_path: Path, mcap_bytes: bytes) -> None:
    path = tmp_path / "cut.mcap"
    assert _scan_checked(path, mcap_bytes) == 10
    for cut in range(len(mcap_bytes)):
        assert _scan_checked(path, mcap_bytes[:cut]) <= 10


def _mcap_records(data: bytes) -> Iterator[int]:
    """Offsets of the top-level records' u64 lengths (opcode byte, then the length)."""
    pos = 8
    while pos + 9 <= len(data):
        yield pos + 1
        (n,) = struct.unpack_from("<Q", data, pos + 1)
        pos += 9 + n


def test_mcap_record_lengths_set_to_2_31(tmp_path: Path, mcap_bytes: bytes) -> None:
    path = tmp_path / "len.mcap"
    offsets = list(_mcap_records(mcap_bytes))
    assert len(offsets) >= 4  # header, schemas/channels or a chunk, data end, summary...
    for offset in offsets:
        for value in (*HUGE, 2**63, 2**64 - 1):
            mutated = bytearray(mcap_bytes)
            struct.pack_into("<Q", mutated, offset, value)
            _scan_checked(path, bytes(mutated))


@FUZZ
@given(data=st.data())
def test_mcap_any_u32_set_to_2_31(tmp_path_factory: pytest.TempPathFactory, mcap_bytes: bytes,
                                 data: st.DataObject) -> None:
    """Every length inside the records (strings, maps, chunk sizes) sits at some offset: try any."""
    path = tmp_path_factory.getbasetemp() / "u32.mcap"
    mutated = bytearray(mcap_bytes)
    struct.pack_into("<I", mutated, data.draw(st.integers(8, len(mcap_bytes) - 4)), data.draw(st.sampled_from(HUGE)))
    _scan_checked(path, bytes(mutated))


@FUZZ
@given(data=st.data())
def test_mcap_random_mutations(tmp_path_factory: pytest.TempPathFactory, mcap_bytes: bytes,
                               data: st.DataObject) -> None:
    path = tmp_path_factory.getbasetemp() / "fuzz.mcap"
    buf = bytearray(mcap_bytes)
    for _ in range(data.draw(st.integers(1, 6))):
        i = data.draw(st.integers(8, len(buf) - 1))
        buf[i] = data.draw(st.integers(0, 255))
    _scan_checked(path, bytes(buf[:data.draw(st.integers(8, len(buf)))]))


@FUZZ
@given(payload=st.binary(max_size=400))
def test_mcap_random_bytes(tmp_path_factory: pytest.TempPathFactory, payload: bytes) -> None:
    _scan_checked(tmp_path_factory.getbasetemp() / "random.mcap", b"\x89MCAP0\r\n" + payload)


def test_joint_states_in_another_order_are_matched_by_name() -> None:
    """A driver may list its joints in its own order: the sample is the same, matched by name; a
    duplicated or unknown name is still refused."""
    import numpy as np
    import pytest

    from hydro_common.errors import MessageError
    from hydro_ros.cdr import JointStateCodec

    ours, theirs = JointStateCodec(["joint1", "joint2", "joint3"]), JointStateCodec(["joint3", "joint1", "joint2"])
    data = theirs.encode(1_000_000, np.array([3.0, 1.0, 2.0]), np.array([30.0, 10.0, 20.0]), np.array([0.3, 0.1, 0.2]))
    stamp, q, v, tau = ours.decode(data)
    assert stamp == 1_000_000 and q.tolist() == [1.0, 2.0, 3.0] and v.tolist() == [10.0, 20.0, 30.0]
    assert tau.tolist() == [0.1, 0.2, 0.3]
    for names in (["joint1", "joint1", "joint2"], ["joint1", "joint2", "joint4"]):
        with pytest.raises(MessageError) as info:
            ours.decode(JointStateCodec(names).encode(0, np.zeros(3), np.zeros(3), np.zeros(3)))
        assert info.value.reason == "names"


def test_a_re_sent_time_reference_is_the_same_run() -> None:
    """plant/time_reference re-sent with a fresh time_ref (as GPS or PTP drivers do) is the same run; a
    later origin is a restarted plant; an earlier one (a stale message) is none. In sim time every run
    starts at 0 and a later time_ref is a restart."""
    from hydro_ros.msgs import is_new_run

    run = (5_000, 100)
    assert is_new_run(None, run, sim_time=False)
    assert not is_new_run(run, (5_000, 200), sim_time=False)
    assert is_new_run(run, (6_000, 200), sim_time=False)
    assert not is_new_run(run, (4_000, 300), sim_time=False)
    assert is_new_run((0, 100), (0, 200), sim_time=True) and not is_new_run((0, 200), (0, 100), sim_time=True)
    assert not is_new_run((0, 100), (0, 100), sim_time=True)


def test_a_stamp_near_the_grid_is_taken_as_its_grid_point() -> None:
    """A driver stamps its sample when it read the sensors, near the sample instant rather than on it:
    within the tolerance it is that grid point; further off it is refused, naming the offset."""
    import pytest

    from hydro_common.errors import MessageError
    from hydro_ros.msgs import SampleGrid

    grid = SampleGrid(1000.0, origin_ns=7_000_000_123)
    assert grid.nearest(grid.stamp_ns(5) + 180_000, 250_000) == grid.stamp_ns(5)
    assert grid.nearest(grid.stamp_ns(5) - 249_000, 250_000) == grid.stamp_ns(5)
    assert grid.nearest(grid.stamp_ns(5), 0) == grid.stamp_ns(5)
    with pytest.raises(MessageError, match=r"\+300 us from the sample grid") as info:
        grid.nearest(grid.stamp_ns(5) + 300_000, 250_000)
    assert info.value.reason == "stamp"
    with pytest.raises(MessageError):
        grid.nearest(grid.origin_ns - 1_000_000, 250_000)  # before sample 0
