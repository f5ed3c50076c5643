"""The real-time set-up of a loop process, as ros2_control's controller_manager and cyclictest make it.

:func:`apply` puts every thread of the process on ``SCHED_FIFO`` at one priority (the loop thread
and the middleware's receive threads, which carry each message to it: a FIFO loop thread waiting on
a normal receive thread would wait behind every other process), locks the process's memory
(``mlockall``: no page fault in a period) and holds ``/dev/cpu_dma_latency`` at 0 (no deep idle
state to wake from). Each step that is not permitted is skipped and named in
:attr:`RealtimeSetup.refused`; the caller warns once. :func:`release` undoes it before the process
tears down (a FIFO thread spinning in a teardown can starve the rest of the machine).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import math
import os
import struct
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

#: ``mlockall`` flags (Linux): the pages mapped now, and every page mapped later.
MCL_CURRENT, MCL_FUTURE = 1, 2
#: The PM QoS device: while a process holds it open with a value written, no CPU idles deeper than that [us].
DMA_LATENCY_DEVICE = "/dev/cpu_dma_latency"
#: The highest SCHED_FIFO priority Linux has.
MAX_PRIORITY = 99
#: The kernel's budget for real-time threads: at most RUNTIME of every PERIOD [us] per CPU (-1: no limit).
RT_RUNTIME, RT_PERIOD = "/proc/sys/kernel/sched_rt_runtime_us", "/proc/sys/kernel/sched_rt_period_us"
#: A SCHED_FIFO loop thread busier than this share of the kernel's budget is about to be throttled.
THROTTLE_MARGIN = 0.9

_held: dict[str, IO[bytes]] = {}  # the open PM QoS request, while the set-up is in force
_locked = False


@dataclass(frozen=True)
class RealtimeSetup:
    """What :func:`apply` put in force: the scheduler, and which of the three steps were refused (why)."""

    priority: int
    fifo: bool = False
    memory_locked: bool = False
    dma_latency_held: bool = False
    refused: tuple[str, ...] = field(default_factory=tuple)

    @property
    def scheduler(self) -> str:
        """One line for ``/diagnostics`` and ``run.json``: e.g. ``SCHED_FIFO 50, mlockall, cpu_dma_latency 0``."""
        if not self.fifo:
            head = "SCHED_OTHER" + (f" (SCHED_FIFO {self.priority} refused)" if self.priority > 0 else "")
        else:
            head = f"SCHED_FIFO {self.priority}"
        extras = [name for name, on in (("mlockall", self.memory_locked),
                                        ("cpu_dma_latency 0", self.dma_latency_held)) if on]
        return ", ".join([head, *extras])


def apply(priority: int) -> RealtimeSetup:
    """Every thread of this process on SCHED_FIFO at ``priority`` (1-99), memory locked, the CPUs
    kept out of deep idle. ``priority`` 0 changes nothing (the default scheduler).

    Raises:
        ValueError: ``priority`` outside 0-99.
    """
    if not 0 <= priority <= MAX_PRIORITY:
        raise ValueError(f"thread priority {priority} is outside 0-{MAX_PRIORITY}")
    if priority == 0 or not sys.platform.startswith("linux"):
        return RealtimeSetup(priority=0)
    refused: list[str] = []
    fifo = _set_fifo(priority, refused)
    locked = _lock_memory(refused)
    held = _hold_dma_latency(refused)
    return RealtimeSetup(priority, fifo, locked, held, tuple(refused))


def release() -> None:
    """Every thread back on the default scheduler, memory unlocked, the PM QoS request dropped."""
    global _locked
    if not sys.platform.startswith("linux"):
        return
    for tid in _threads():
        try:
            if os.sched_getscheduler(tid) == os.SCHED_FIFO:
                os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))
        except OSError:
            pass
    if _locked:
        _libc().munlockall()
        _locked = False
    device = _held.pop(DMA_LATENCY_DEVICE, None)
    if device is not None:
        device.close()


def rt_budget() -> tuple[float, float] | None:
    """The kernel's real-time budget as (runtime, period) [s]: SCHED_FIFO threads get at most ``runtime``
    of each ``period`` on a CPU, and are stopped for the rest (RT throttling). None: no limit (-1), or
    not Linux."""
    try:
        runtime, period = int(Path(RT_RUNTIME).read_text()), int(Path(RT_PERIOD).read_text())
    except (OSError, ValueError):
        return None
    return None if runtime < 0 or period <= 0 else (runtime * 1e-6, period * 1e-6)


class ThreadLoad:
    """The CPU share of the calling thread over windows of at least ``window`` [s] (CPU time over wall time)."""

    def __init__(self, window: float = 0.5) -> None:
        self._window_ns = int(window * 1e9)
        self._cpu, self._wall = time.thread_time_ns(), time.monotonic_ns()
        self.last = float("nan")

    def share(self) -> float:
        """The calling thread's CPU share, 0-1, over the window that ended last (nan before the first)."""
        cpu, wall = time.thread_time_ns(), time.monotonic_ns()
        if wall - self._wall >= self._window_ns:
            self.last = (cpu - self._cpu) / (wall - self._wall)
            self._cpu, self._wall = cpu, wall
        return self.last


def throttle_warning(setup: RealtimeSetup, share: float) -> str | None:
    """The warning for a SCHED_FIFO loop thread that uses ``share`` of a CPU, close to the kernel's
    real-time budget (it will be stopped for the rest of each budget period), or None."""
    budget = rt_budget()
    if not setup.fifo or budget is None or math.isnan(share):  # (nan: not measured yet)
        return None
    runtime, period = budget
    if share < THROTTLE_MARGIN * runtime / period:
        return None
    return (f"the loop thread used {100 * share:.0f} % of a CPU under SCHED_FIFO; the kernel stops SCHED_FIFO threads "
            f"for {1e3 * (period - runtime):.0f} ms of every {period:g} s beyond {100 * runtime / period:.0f} % "
            "(kernel.sched_rt_runtime_us), which stalls the loop: set kernel.sched_rt_runtime_us to -1, or "
            "thread_priority: 0")


def _threads() -> list[int]:
    try:
        return [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        return [0]


def _set_fifo(priority: int, refused: list[str]) -> bool:
    done = 0
    for tid in _threads():
        try:
            os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
            done += 1
        except ProcessLookupError:  # a thread that ended meanwhile
            continue
        except OSError as exc:
            refused.append(f"SCHED_FIFO {priority}: {exc.strerror or exc}")
            release()  # all threads or none: a FIFO thread waiting on a normal one gains nothing
            return False
    return done > 0


def _lock_memory(refused: list[str]) -> bool:
    global _locked
    if _locked:
        return True
    libc = _libc()
    if libc.mlockall(MCL_CURRENT | MCL_FUTURE) != 0:
        refused.append(f"mlockall: {os.strerror(ctypes.get_errno())}")
        return False
    _locked = True
    return True


def _hold_dma_latency(refused: list[str]) -> bool:
    if DMA_LATENCY_DEVICE in _held:
        return True
    try:
        device = open(DMA_LATENCY_DEVICE, "wb", buffering=0)  # noqa: SIM115 (held open while in force)
    except OSError as exc:
        refused.append(f"{DMA_LATENCY_DEVICE}: {exc.strerror or exc}")
        return False
    try:
        device.write(struct.pack("i", 0))
    except OSError as exc:
        device.close()
        refused.append(f"{DMA_LATENCY_DEVICE}: {exc.strerror or exc}")
        return False
    _held[DMA_LATENCY_DEVICE] = device
    return True


def _libc() -> ctypes.CDLL:
    return ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
