"""``hydro-shm-clean`` (hydro_ros.shm_clean) on a stand-in for ``/dev/shm``: the data segments of
processes that are gone are removed, those of live participants, young ones and the listening ports
are kept; then one real participant's segment, held by a live process and left by a killed one."""

from __future__ import annotations

import fcntl
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from hydro_ros.shm_clean import main, remove_segments, stale_segments
from ros_helpers import PYTHON, ros_domain, ros_env


def make_segment(shm: Path, name: str, age_s: float = 3600.0, size: int = 4096) -> Path:
    segment, lock = shm / name, shm / f"{name}_el"
    segment.write_bytes(b"\0" * size)
    lock.touch()
    for path in (segment, lock):
        os.utime(path, (time.time() - age_s, time.time() - age_s))
    return segment


def test_only_unlocked_old_segments_are_stale(tmp_path: Path) -> None:
    dead = make_segment(tmp_path, "fastrtps_00238ce9fb11e1a3")
    fast_dds_3 = make_segment(tmp_path, "fastdds_0043f1b51f5b837d")
    live = make_segment(tmp_path, "fastrtps_0054a620c2b2b404")
    young = make_segment(tmp_path, "fastrtps_0065a620c2b2b404", age_s=5.0)
    lockless = tmp_path / "fastrtps_0076a620c2b2b404"
    lockless.write_bytes(b"\0")
    port = make_segment(tmp_path, "fastrtps_port7411")  # a listening port, not a segment
    other = make_segment(tmp_path, "fastrtps_not_a_segment")
    held = os.open(tmp_path / f"{live.name}_el", os.O_RDONLY)
    fcntl.flock(held, fcntl.LOCK_EX)  # as its living participant holds it
    try:
        stale = stale_segments(tmp_path, min_age_s=60.0)
        assert stale == sorted([dead, fast_dds_3]), stale
        assert remove_segments(stale) == (2, 2 * 4096)
        kept = {p.name for p in tmp_path.iterdir()}
        assert kept == {live.name, f"{live.name}_el", young.name, f"{young.name}_el", lockless.name, port.name,
                        f"{port.name}_el", other.name, f"{other.name}_el"}, kept
    finally:
        os.close(held)


def test_the_command_line_dry_run_removes_nothing(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    dead = make_segment(tmp_path, "fastrtps_00238ce9fb11e1a3", size=1_000_000)
    assert main(["--dir", str(tmp_path), "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert str(dead) in out and "1 stale Fast DDS segments, 1.0 MB (dry run" in out and dead.exists()
    assert main(["--dir", str(tmp_path)]) == 0
    assert "removed 1 stale Fast DDS segments" in capsys.readouterr().out and not dead.exists()


def test_bad_arguments_get_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--dir", str(tmp_path / "missing")]) == 2
    assert main(["--dir", str(tmp_path), "--min-age", "-1"]) == 2
    err = capsys.readouterr().err.splitlines()
    assert err == [f"hydro-shm-clean: {tmp_path / 'missing'} is not a folder",
                   "hydro-shm-clean: --min-age -1 is negative"], err


PARTICIPANT = """
import sys, time, rclpy
rclpy.init()
node = rclpy.create_node("shm_clean_probe")
print("up", flush=True)
time.sleep(60)
"""


@pytest.mark.skipif(not Path("/dev/shm").is_dir(), reason="no /dev/shm: Fast DDS has no shared-memory transport here")
def test_a_live_participants_segment_is_kept_and_a_killed_ones_removed() -> None:
    before = set(os.listdir("/dev/shm"))
    proc = subprocess.Popen([PYTHON, "-c", PARTICIPANT], env=ros_env(ros_domain()), stdout=subprocess.PIPE,
                            stderr=subprocess.DEVNULL, text=True)
    try:
        assert proc.stdout is not None and proc.stdout.readline().strip() == "up"
        deadline = time.monotonic() + 10.0
        mine: list[Path] = []
        while not mine and time.monotonic() < deadline:  # the segment is made with the participant
            mine = [Path("/dev/shm", n) for n in set(os.listdir("/dev/shm")) - before
                    if n.startswith("fastrtps_") and not n.startswith("fastrtps_port") and not n.endswith("_el")]
            time.sleep(0.05)
        assert len(mine) == 1, mine
        segment = mine[0]
        # age 0: its lock alone must keep it (the path works: an unlocked one of age 0 is stale, below)
        assert segment not in stale_segments(Path("/dev/shm"), min_age_s=0.0)
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        assert segment in stale_segments(Path("/dev/shm"), min_age_s=0.0)
        size = segment.stat().st_size
        assert remove_segments([segment]) == (1, size)
        assert not segment.exists() and not Path(f"{segment}_el").exists()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_the_console_script_runs(tmp_path: Path) -> None:
    make_segment(tmp_path, "fastrtps_00238ce9fb11e1a3")
    script = Path(sys.executable).parent / "hydro-shm-clean"
    assert script.exists(), f"{script}: run make setup"
    out = subprocess.run([str(script), "--dir", str(tmp_path), "--dry-run"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and "1 stale Fast DDS segments" in out.stdout, (out.stdout, out.stderr)
