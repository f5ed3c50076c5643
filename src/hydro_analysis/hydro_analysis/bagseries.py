"""Decode a recorded run (the topics of docs/interfaces.md) into numpy time series.

:func:`load_run` reads ``joint_states`` and ``reference`` (required) and pairs them by
stamp (exact): sample ``k`` is the ``joint_states`` message stamped ``t_k`` with the ``reference``
point stamped ``t_k`` (``header.stamp + time_from_start``: one point a message with
``time_from_start`` 0, or several), ``t`` is that stamp in seconds -- the series ``hydro-sim``
computes its metrics on. Optional topics add series with their own time axes: ``actuator_pressures``
(its stamps), ``valve_command`` (at the stamp of the sample each answers; in bags of the
earlier ``Float64MultiArray`` layout at its bag time, as below) and ``controller/signals`` (no header:
their bag times, moved onto the stamp time line by the median offset between the bag times and
stamps of ``joint_states``).
With non-ideal sensors the plant publishes its true state on ``plant/true_joint_states``: when the
bag has it for every paired sample, ``position``, ``velocity``, ``effort`` are the truth (what the
report scores) and ``measured_position``, ``measured_velocity``, ``measured_effort`` the sensors'.
The controller's name comes from ``/diagnostics`` (key ``controller_type``), else the bag's
``custom_data`` ``controller_type``, else the bag's name. Any number of joints, in
``joint_states.name`` order (other topics are reordered by their joint names where they have them).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from itertools import pairwise
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.serde import SerdeError

from hydro_bag.bagio import Bag, open_bag
from hydro_bag.bagtopics import REPORT_REQUIRED_TOPICS
from hydro_bag.recorder import default_typestore
from hydro_common.errors import CorruptBagError
from hydro_common.series import RunSeries

OPTIONAL_TOPICS = ("actuator_pressures", "valve_command", "controller/signals", "/diagnostics",
                   "plant/true_joint_states")


@dataclass
class TimedSeries:
    """Samples of one signal: ``t`` [s] ``(M,)`` and ``values`` ``(M, n)``."""

    t: np.ndarray
    values: np.ndarray


@dataclass
class BagRun:
    """A run read from a bag. Paired series are ``(N, n)`` on ``t`` ``(N,)`` [s]."""

    bag: str
    name: str
    controller: str
    controller_source: str  # "diagnostics", "custom_data" or "bag name"
    joint_names: list[str]
    t: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray
    reference: np.ndarray
    reference_velocity: np.ndarray
    reference_acceleration: np.ndarray
    pressure_1: TimedSeries | None = None
    pressure_2: TimedSeries | None = None
    command: TimedSeries | None = None
    signals: dict[str, TimedSeries] = field(default_factory=dict)
    measured_position: np.ndarray | None = None  # the sensors' readings when the truth was recorded
    measured_velocity: np.ndarray | None = None
    measured_effort: np.ndarray | None = None
    unpaired: int = 0  # joint_states samples without a reference of the same stamp
    unused_references: int = 0  # reference points without a sample (e.g. published ahead of the run's end)
    duplicates: int = 0  # joint_states samples of a stamp already seen, with other values
    resent: int = 0  # ... with the same values (a lockstep plant sent a waiting sample again)
    truncation: str | None = None
    counts: dict[str, int] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)


def _stamp_ns(msg: Any) -> int:
    return int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)


def _as_row(values: Any, n: int) -> np.ndarray:
    row = np.asarray(values, dtype=float)
    return row if row.size == n else np.full(n, np.nan)


def _reorder(names: list[str], joints: list[str], what: str) -> np.ndarray | None:
    """Column index mapping ``names`` onto ``joints`` (``None``: same order or no names)."""
    if not names or names == joints:
        return None
    if not set(names) >= set(joints):
        raise CorruptBagError("", f"{what}: joint names {names} do not cover the joint_states joints {joints}")
    return np.array([names.index(j) for j in joints])


@dataclass
class _Collected:
    """What one pass over the bag keeps of each topic (decoded rows, not messages)."""

    names: list[str] | None = None
    #: joint_states samples, the truth and reference points (at ``header.stamp + time_from_start``) by stamp
    series: RunSeries = field(default_factory=RunSeries)
    bag_times: dict[int, int] = field(default_factory=dict)  # each filed sample's bag time [ns]
    bad_references: int = 0  # reference messages skipped: time_from_start negative or not increasing
    pressures: list[tuple[int, list[str], np.ndarray, np.ndarray]] = field(default_factory=list)
    #: (time [ns], stamped, u): a stamped command's time is the stamp of the sample it answers, on
    #: the stamp time line; an unstamped one's (the Float64MultiArray layout) its bag time
    commands: list[tuple[int, bool, np.ndarray]] = field(default_factory=list)
    signals: list[tuple[int, list[str], int, int, np.ndarray]] = field(default_factory=list)
    controller: str | None = None


def _collect(bag: Bag, topics: dict[str, str]) -> _Collected:
    """Decode every message of ``topics`` (role -> bag topic) in one pass over the bag."""
    store = default_typestore()
    role = {topic: name for name, topic in topics.items()}
    out = _Collected()
    label = str(bag.path)
    for raw in bag.messages(list(role)):
        what = role[raw.topic]
        try:
            msg: Any = store.deserialize_cdr(raw.data, raw.msgtype)  # rosbags types it `object`
        except (SerdeError, ValueError, IndexError, KeyError, UnicodeDecodeError) as exc:
            raise CorruptBagError(label, f"{what}: a message at bag time {raw.timestamp} ns does not decode as "
                                         f"{raw.msgtype}: {exc}") from exc
        if what == "joint_states":
            names = list(msg.name)
            if out.names is None:
                if not names:
                    raise CorruptBagError(label, "joint_states: the first message names no joints")
                out.names = names
            elif names != out.names:
                raise CorruptBagError(label, f"joint_states: joint names change from {out.names} to {names}")
            stamp = _stamp_ns(msg)
            n = len(names)
            if out.series.add_state(stamp, _as_row(msg.position, n), _as_row(msg.velocity, n),
                                    _as_row(msg.effort, n)):
                out.bag_times[stamp] = raw.timestamp
        elif what == "plant/true_joint_states":
            names = list(msg.name)
            m = len(names) or len(msg.position)
            out.series.add_truth(_stamp_ns(msg), _as_row(msg.position, m), _as_row(msg.velocity, m),
                                 _as_row(msg.effort, m))
        elif what == "reference":
            _reference_points(msg, out)
        elif what == "actuator_pressures":
            names = list(msg.name)
            m = len(names) or len(msg.position)
            out.pressures.append((_stamp_ns(msg), names, _as_row(msg.position, m), _as_row(msg.velocity, m)))
        elif what == "valve_command":
            if hasattr(msg, "layout"):  # std_msgs/Float64MultiArray: the layout before the stamped command
                out.commands.append((raw.timestamp, False,
                                     np.asarray(msg.data, dtype=float)[int(msg.layout.data_offset):]))
            else:  # sensor_msgs/JointState, stamped with the sample it answers
                u = _as_row(msg.position, len(msg.position))
                names = list(msg.name)
                if out.names and names and sorted(names) == sorted(out.names) and names != out.names:
                    u = u[[names.index(name) for name in out.names]]
                out.commands.append((_stamp_ns(msg), True, u))
        elif what == "controller/signals":
            dims = msg.layout.dim
            if len(dims) >= 2:
                names = [x.strip() for x in str(dims[0].label).split(",")]
                data = np.asarray(msg.data, dtype=float)[int(msg.layout.data_offset):]
                out.signals.append((raw.timestamp, names, int(dims[0].size), int(dims[1].size), data))
        elif what == "/diagnostics" and out.controller is None:
            for status in msg.status:
                for kv in status.values:
                    if kv.key == "controller_type" and kv.value and out.controller is None:
                        out.controller = str(kv.value)
    return out


def _reference_points(msg: Any, out: _Collected) -> None:
    """File each point of a ``reference`` message at ``header.stamp + time_from_start`` (one point with
    ``time_from_start`` 0, or several), the first message of a stamp kept; a message whose
    ``time_from_start`` is negative or not increasing is skipped whole (counted in ``bad_references``)."""
    stamp = _stamp_ns(msg)
    offsets = [int(p.time_from_start.sec) * 1_000_000_000 + int(p.time_from_start.nanosec) for p in msg.points]
    if offsets and (offsets[0] < 0 or any(b <= a for a, b in pairwise(offsets))):
        out.bad_references += 1
        return
    names = list(msg.joint_names)
    for p, offset in zip(msg.points, offsets, strict=True):
        m = len(names) or len(p.positions)
        out.series.add_reference(stamp + offset, _as_row(p.positions, m), _as_row(p.velocities, m),
                                 _as_row(p.accelerations, m), names)


def load_run(path: str | Path, bag: Bag | None = None) -> BagRun:
    """Read the run recorded in the bag at ``path`` (or the open ``bag``).

    Raises :class:`~hydro_common.errors.MissingTopicsError` if ``joint_states`` or ``reference``
    is absent, :class:`~hydro_common.errors.CorruptBagError` if they cannot be decoded or share no
    stamp, and the errors of :func:`~hydro_bag.bagio.open_bag`.
    """
    own = bag is None
    if bag is None:
        bag = open_bag(path, warn=False)
    try:
        return _load(bag)
    except CorruptBagError as exc:
        if exc.path:
            raise
        raise CorruptBagError(str(bag.path), exc.message) from exc
    finally:
        if own:
            bag.close()


def _load(bag: Bag) -> BagRun:
    topics = dict(bag.require(REPORT_REQUIRED_TOPICS))
    topics.update({name: t for name in OPTIONAL_TOPICS if (t := bag.resolve(name)) is not None})
    c = _collect(bag, topics)
    label = str(bag.path)
    if c.names is None:
        raise CorruptBagError(label, f"joint_states: the bag lists {bag.topics[topics['joint_states']].count} "
                                     "messages, but none could be read")
    joints, n = c.names, len(c.names)
    try:
        paired = c.series.pair(joints)
    except ValueError as exc:
        raise CorruptBagError("", str(exc)) from exc
    stamps = paired.stamps
    if not stamps:
        raise CorruptBagError(label, "joint_states and reference share no header.stamp; nothing to pair")
    if c.controller:
        controller, source = c.controller, "diagnostics"
    elif bag.custom_data.get("controller_type"):
        controller, source = bag.custom_data["controller_type"], "custom_data"
    else:
        controller, source = bag.name, "bag name"
    run = BagRun(label, bag.name, controller, source, joints, paired.t, paired.position, paired.velocity,
                 paired.effort, paired.reference, paired.reference_velocity, paired.reference_acceleration,
                 unpaired=paired.unpaired, unused_references=paired.unused_references,
                 duplicates=c.series.duplicates, resent=c.series.resent,
                 truncation=bag.truncation, counts={topic: info.count for topic, info in bag.topics.items()})
    if c.bad_references:
        run.notes.append(f"reference messages skipped, their time_from_start negative or not increasing: "
                         f"{c.bad_references}")
    _truth(c, run, paired.truth)
    offset = int(np.median([bag_ns - stamp for stamp, bag_ns in c.bag_times.items()]))
    _pressures(c, run)
    if c.commands:
        seen: set[int] = set()
        rows = []
        for ts, stamped, u in c.commands:
            if stamped and ts in seen:  # the same answer sent again (a lockstep resend)
                continue
            seen.add(ts)
            rows.append((ts if stamped else ts - offset, u))
        run.command = TimedSeries(np.array([ts for ts, _ in rows], dtype=float) / 1e9,
                                  np.array([_as_row(u, n) for _, u in rows]))
    _signals(c, run, offset)
    return run


def _truth(c: _Collected, run: BagRun, truth: tuple[np.ndarray, np.ndarray, np.ndarray] | None) -> None:
    """Score the truth: ``position``, ``velocity``, ``effort`` from ``plant/true_joint_states``."""
    if not c.series.truth:
        return
    if truth is None:
        run.notes.append("plant/true_joint_states does not cover every sample: the measurement is scored")
        return
    run.measured_position, run.measured_velocity, run.measured_effort = run.position, run.velocity, run.effort
    run.position, run.velocity, run.effort = truth
    run.notes.append("scored on the plant's truth (plant/true_joint_states); joint_states carried the sensors")


def _pressures(c: _Collected, run: BagRun) -> None:
    if not c.pressures:
        return
    try:
        rows = []
        for _, names, p1, p2 in c.pressures:
            idx = _reorder(names, run.joint_names, "actuator_pressures")
            rows.append((p1, p2) if idx is None else (p1[idx], p2[idx]))
    except CorruptBagError as exc:
        run.notes.append(f"actuator_pressures skipped: {exc.message}")
        return
    n = len(run.joint_names)
    t = np.array([stamp for stamp, *_ in c.pressures], dtype=float) / 1e9
    run.pressure_1 = TimedSeries(t, np.array([_as_row(p1, n) for p1, _ in rows]))
    run.pressure_2 = TimedSeries(t, np.array([_as_row(p2, n) for _, p2 in rows]))


def _signals(c: _Collected, run: BagRun, offset: int) -> None:
    if not c.signals:
        return
    n = len(run.joint_names)
    names = c.signals[0][1]
    t: list[int] = []
    rows: list[np.ndarray] = []
    for ts, these, count, joints, data in c.signals:
        if these != names:
            run.notes.append(f"controller/signals: signal names change at bag time {ts} ns; later messages skipped")
            break
        if joints != n or count != len(names) or data.size < count * n:
            run.notes.append(f"controller/signals skipped: layout {count} x {joints} for {len(names)} names, "
                             f"{data.size} values, n = {n}")
            return
        t.append(ts - offset)
        rows.append(data[: count * n].reshape(count, n))
    ts_s = np.asarray(t, dtype=float) / 1e9
    stacked = np.array(rows)  # (M, count, n)
    run.signals = {name: TimedSeries(ts_s, stacked[:, i, :]) for i, name in enumerate(names)}
