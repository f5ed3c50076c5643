"""The controller node's counters of a run and of its gain changes, and the silence before a sample."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class RunCounters:
    """What the node's updates of the current run came to besides a command (reset at ``cleanup``)."""

    non_finite_commands: int = 0  # commands not published: non-finite
    rejected_updates: int = 0  # updates whose new state was non-finite or absurd (the state kept)
    paced_updates: int = 0  # updates with k2 scaled down (timing.k2_interval_margin)
    gain_scale_min: float = 1.0  # the smallest k2 scale of the run
    repeated_commands: int = 0  # lockstep: commands sent again for a sample the plant sent again


@dataclass
class GainChanges:
    """Run-time gain changes (``set_parameters`` on ``gains.*`` and ``pid.*``) over the node's life."""

    applied: int = 0
    refused: int = 0


@dataclass
class ArrivalGap:
    """The silence before the latest ``joint_states`` message: it tells a plant gone (perhaps restarted)
    from a late reference (monotonic clock, ns)."""

    last_ns: int | None = None  # the latest message's arrival
    silence_ns: int = 0  # the time between it and the one before

    def note(self, now_ns: int) -> None:
        """A message arrived at ``now_ns``."""
        self.silence_ns, self.last_ns = now_ns - (self.last_ns or now_ns), now_ns
