"""The loop processes' real-time set-up (hydro_ros.realtime) and the owner's process check (hydro_ros.owner).

Each set-up runs in a child process: SCHED_FIFO and mlockall in the test process itself would
outlive a failed test.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

from hydro_ros.owner import process_alive

PROBE = """
import json, os, sys, threading, time
from hydro_ros import realtime
if len(sys.argv) > 2:
    os.setgid(65534); os.setuid(65534)  # nobody: no CAP_SYS_NICE, no CAP_IPC_LOCK
stop = threading.Event()
worker = threading.Thread(target=stop.wait)  # a thread that exists before the set-up (as the middleware's do)
worker.start()
setup = realtime.apply(int(sys.argv[1]))
tids = [int(t) for t in os.listdir("/proc/self/task")]
during = sorted({os.sched_getscheduler(t) for t in tids})
realtime.release()
after = sorted({os.sched_getscheduler(t) for t in tids})
stop.set(); worker.join()
print(json.dumps({"scheduler": setup.scheduler, "refused": setup.refused, "fifo": setup.fifo,
                  "during": during, "after": after, "fifo_policy": os.SCHED_FIFO, "other": os.SCHED_OTHER}))
"""

linux_root = pytest.mark.skipif(not sys.platform.startswith("linux") or os.geteuid() != 0,
                                reason="needs Linux and root (CI and this machine run as root)")


def _probe(*args: str) -> dict:
    out = subprocess.run([sys.executable, "-c", PROBE, *args], capture_output=True, text=True, timeout=60,
                         check=True)
    return json.loads(out.stdout)


@linux_root
def test_every_thread_goes_fifo_and_back() -> None:
    r = _probe("50")
    assert r["fifo"] and r["refused"] == [], r
    assert r["during"] == [r["fifo_policy"]], r  # the thread started before the set-up too
    assert r["after"] == [r["other"]], r
    assert r["scheduler"] == "SCHED_FIFO 50, mlockall, cpu_dma_latency 0", r


@linux_root
def test_an_unprivileged_process_falls_back_and_says_why() -> None:
    r = _probe("50", "as-nobody")
    assert not r["fifo"] and r["during"] == [r["other"]], r
    assert r["scheduler"].startswith("SCHED_OTHER (SCHED_FIFO 50 refused)"), r
    assert any(reason.startswith("SCHED_FIFO 50:") for reason in r["refused"]), r


def test_priority_zero_changes_nothing_and_a_bad_one_is_refused() -> None:
    from hydro_ros import realtime

    assert realtime.apply(0).scheduler == "SCHED_OTHER"
    with pytest.raises(ValueError, match="outside 0-99"):
        realtime.apply(100)


def _gid(pid: int, host: bytes = b"\x78\xfd") -> bytes:
    return b"\x01\x0f" + host + bytes([pid & 0xFF, (pid >> 8) & 0xFF]) + bytes(10)


def test_a_participant_process_is_alive_while_its_pid_is(tmp_path: Path) -> None:
    (tmp_path / "4242").mkdir()
    (tmp_path / "self").mkdir()
    own = _gid(1)
    assert process_alive(_gid(4242), own, str(tmp_path)) is True
    assert process_alive(_gid(4242 + 0x10000), own, str(tmp_path)) is True  # same low bits: the safe side
    assert process_alive(_gid(4243), own, str(tmp_path)) is False
    assert process_alive(_gid(4243, host=b"\x00\x01"), own, str(tmp_path)) is None  # another host: unknown
    assert process_alive(_gid(4243), None, str(tmp_path)) is None


def test_this_process_is_alive_by_its_own_gid_layout() -> None:
    assert process_alive(_gid(os.getpid()), _gid(1)) is True


def test_a_fifo_loop_near_the_kernel_budget_is_warned_about(monkeypatch: pytest.MonkeyPatch) -> None:
    from hydro_ros import realtime

    fifo = realtime.RealtimeSetup(priority=50, fifo=True)
    monkeypatch.setattr(realtime, "rt_budget", lambda: (0.95, 1.0))
    warning = realtime.throttle_warning(fifo, 0.9)
    assert warning is not None and "kernel.sched_rt_runtime_us" in warning and "thread_priority: 0" in warning
    assert realtime.throttle_warning(fifo, 0.5) is None
    assert realtime.throttle_warning(fifo, float("nan")) is None
    assert realtime.throttle_warning(realtime.RealtimeSetup(priority=0), 0.99) is None  # not FIFO: nothing stops it
    monkeypatch.setattr(realtime, "rt_budget", lambda: None)  # kernel.sched_rt_runtime_us = -1
    assert realtime.throttle_warning(fifo, 0.99) is None


def test_thread_load_measures_the_calling_threads_share() -> None:
    import time

    from hydro_ros.realtime import ThreadLoad

    assert math.isnan(ThreadLoad(window=10.0).share())  # before a whole window
    load = ThreadLoad(window=0.2)
    end = time.monotonic() + 0.25
    while time.monotonic() < end:
        pass
    busy = load.share()
    assert 0.5 < busy <= 1.05, busy
    time.sleep(0.25)
    assert load.share() < 0.5


class _Logger:
    def __init__(self) -> None:
        self.lines: list[str] = []

    def info(self, text: str) -> None:
        self.lines.append(text)

    def warning(self, text: str) -> None:
        self.lines.append(text)


class _Node:
    """What the runtime reads and writes of a node for the real-time set-up."""

    def __init__(self, priority: int, on_activate: bool = False) -> None:
        from hydro_ros import realtime

        self.realtime_priority = priority
        self.realtime_setup = realtime.RealtimeSetup(priority=0)
        self.REALTIME_ON_ACTIVATE = on_activate
        self.log = _Logger()

    def get_logger(self) -> _Logger:
        return self.log


def test_the_runtime_applies_the_priority_a_node_asks_for(monkeypatch: pytest.MonkeyPatch) -> None:
    from hydro_ros import realtime, runtime

    applied: list[int] = []

    def fake_apply(priority: int) -> realtime.RealtimeSetup:
        applied.append(priority)
        return realtime.RealtimeSetup(priority=priority, fifo=True, memory_locked=True)

    monkeypatch.setattr(realtime, "apply", fake_apply)
    monkeypatch.setattr(realtime, "release", lambda: applied.append(-1))
    monkeypatch.setattr(runtime, "freeze_heap", lambda: None)
    plain, lifecycle, none = _Node(40), _Node(50, on_activate=True), _Node(0)
    runtime.prepare_loop([plain, lifecycle, none])
    assert applied == [40]  # the lifecycle node waits for its activation; priority 0 asks for nothing
    assert plain.realtime_setup.fifo and "real-time set-up: SCHED_FIFO 40" in plain.log.lines[0]
    runtime.enter_realtime(lifecycle)  # as HydroLifecycleNode.on_activate does
    runtime.enter_realtime(lifecycle)  # a second activation: once is enough
    assert applied == [40, 50]
    runtime.leave_realtime(lifecycle)
    assert applied == [40, 50, -1] and lifecycle.realtime_setup.priority == 0
