"""The sample grid of a plant run and the test for a new run: plain integers, no rclpy.

Sample ``k`` of a run is stamped ``origin + k * dt_ns`` with ``dt_ns`` the control period in
integer nanoseconds; the index ``k`` is recovered exactly from the stamp, and the time the core
sees is ``k * dt`` with ``dt = 1.0 / control_rate_hz``, the float ``hydro-sim`` uses.
:mod:`hydro_ros.msgs` re-exports both for the nodes.
"""

from __future__ import annotations

from dataclasses import dataclass

from hydro_common.errors import MessageError


@dataclass(frozen=True)
class SampleGrid:
    """Sample times of a run: sample ``k`` is stamped ``origin_ns + k * dt_ns``.

    ``dt`` is the control period as the core computes it (``1.0 / rate``); ``dt_ns`` the same period
    rounded to integer nanoseconds (exact for 1 kHz). The core's time of sample ``k`` is ``k * dt``.
    """

    rate_hz: float
    origin_ns: int = 0

    @property
    def dt(self) -> float:
        return 1.0 / self.rate_hz

    @property
    def dt_ns(self) -> int:
        return max(1, round(1e9 / self.rate_hz))

    def stamp_ns(self, k: int) -> int:
        return self.origin_ns + k * self.dt_ns

    def time(self, k: int) -> float:
        """The core's time of sample ``k`` [s], computed as ``hydro-sim`` does."""
        return k * self.dt

    def index(self, stamp_ns: int) -> int:
        """The sample index of a stamp; raises :class:`MessageError` for a stamp off the grid."""
        k, rest = divmod(stamp_ns - self.origin_ns, self.dt_ns)
        if rest != 0 or k < 0:
            raise MessageError("stamp", f"stamp {stamp_ns} ns is not on the sample grid "
                                        f"{self.origin_ns} + k * {self.dt_ns} ns")
        return int(k)

    def nearest(self, stamp_ns: int, tolerance_ns: int) -> int:
        """The stamp of the grid point nearest ``stamp_ns`` if it is at most ``tolerance_ns`` away (a
        driver's sensor stamp near its sample instant); raises :class:`MessageError` otherwise."""
        k, rest = divmod(stamp_ns - self.origin_ns + self.dt_ns // 2, self.dt_ns)
        off = rest - self.dt_ns // 2
        if abs(off) > tolerance_ns or k < 0:
            raise MessageError("stamp", f"stamp {stamp_ns} ns is {off * 1e-3:+.0f} us from the sample grid "
                                        f"{self.origin_ns} + k * {self.dt_ns} ns "
                                        f"(tolerance {tolerance_ns * 1e-3:g} us)")
        return self.stamp_ns(int(k))

    def with_origin(self, origin_ns: int) -> SampleGrid:
        return SampleGrid(self.rate_hz, origin_ns)


def is_new_run(current: tuple[int, int] | None, run: tuple[int, int], sim_time: bool) -> bool:
    """Whether ``run`` (``(origin_ns, started_ns)``) is a new plant run after ``current``.

    On the wall clock a run is its grid's origin, and a restarted plant's is later: the same origin
    with a fresh ``time_ref`` (a driver that re-sends its time reference, as GPS or PTP drivers do) is
    the same run, and an earlier origin (a stale message) is none. In sim time every run starts at
    stamp 0, so a later ``time_ref`` tells a restarted plant apart.
    """
    if current is None:
        return True
    if sim_time:
        return (run[0] == current[0] and run[1] > current[1]) or run[0] > current[0]
    return run[0] > current[0]
