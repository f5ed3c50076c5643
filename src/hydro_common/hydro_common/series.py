"""A run's series by stamp: joint samples, truth and reference points, one duplicate rule, paired."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np


@dataclass
class PairedSeries:
    """The samples that have a reference point of the same stamp, in stamp order; arrays ``(N, n)``.

    ``truth`` is ``(position, velocity, effort)`` of the truth when every paired stamp has a truth row of
    ``n`` values, else None. ``unpaired``: samples without a reference point; ``unused_references``:
    reference points without a sample.
    """

    stamps: list[int]
    t: np.ndarray  # (N,) [s]: the stamps in seconds
    position: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray
    reference: np.ndarray
    reference_velocity: np.ndarray
    reference_acceleration: np.ndarray
    truth: tuple[np.ndarray, np.ndarray, np.ndarray] | None
    unpaired: int
    unused_references: int


@dataclass
class GridSeries:
    """The series at given stamps, ``(N, n)``, NaN where nothing was filed, and which stamps have what."""

    series: dict[str, np.ndarray]  # position, velocity, effort, reference, reference_velocity, ..._acceleration
    truth: dict[str, np.ndarray]  # position, velocity, effort of the truth
    have_state: np.ndarray  # (N,) bool
    have_reference: np.ndarray
    have_truth: np.ndarray


STATE_KEYS = ("position", "velocity", "effort")
REFERENCE_KEYS = ("reference", "reference_velocity", "reference_acceleration")


def _row(a: object, b: object, c: object) -> np.ndarray:
    row = np.array((a, b, c), dtype=float)
    if row.ndim != 2:
        raise ValueError(f"a sample's three arrays must be 1-D of one length, got shape {row.shape}")
    return row


def _file(table: dict[int, np.ndarray], stamp: int, row: np.ndarray) -> str:
    """File ``row`` at ``stamp`` unless the stamp has one: ``filed``, else ``resent`` (the same values,
    NaN equal to NaN) or ``duplicate`` (the first row kept)."""
    first = table.get(stamp)
    if first is None:
        table[stamp] = row
        return "filed"
    return "resent" if np.array_equal(first, row, equal_nan=True) else "duplicate"


class RunSeries:
    """A run's joint samples, truth and reference points, filed by stamp [ns], and their pairing.

    A second sample (or truth row) of a stamp is counted, never filed: ``resent`` when its values equal
    the first's (NaN equal to NaN), else ``duplicates`` (``truth_resent``, ``truth_duplicates`` for the
    truth). A second reference point of a stamp is ignored. Rows are copied: ``(3, m)`` arrays in
    :attr:`states`, :attr:`truth` (position [rad], velocity [rad/s], effort [N*m]) and
    :attr:`references` (position, velocity, acceleration, with the point's joint names or ``()``).
    """

    def __init__(self) -> None:
        self.states: dict[int, np.ndarray] = {}
        self.truth: dict[int, np.ndarray] = {}
        self.references: dict[int, tuple[np.ndarray, tuple[str, ...]]] = {}
        self.duplicates = 0
        self.resent = 0
        self.truth_duplicates = 0
        self.truth_resent = 0

    def add_state(self, stamp: int, position: Sequence[float] | np.ndarray, velocity: Sequence[float] | np.ndarray,
                  effort: Sequence[float] | np.ndarray) -> bool:
        """File a joint sample at ``stamp`` [ns]; True if filed, False if the stamp had one (counted).

        Raises:
            ValueError: the three arrays are not 1-D of one length.
        """
        kind = _file(self.states, stamp, _row(position, velocity, effort))
        if kind == "resent":
            self.resent += 1
        elif kind == "duplicate":
            self.duplicates += 1
        return kind == "filed"

    def add_truth(self, stamp: int, position: Sequence[float] | np.ndarray, velocity: Sequence[float] | np.ndarray,
                  effort: Sequence[float] | np.ndarray) -> bool:
        """File the plant's true state at ``stamp`` [ns], as :meth:`add_state` (its own counters).

        Raises:
            ValueError: the three arrays are not 1-D of one length.
        """
        kind = _file(self.truth, stamp, _row(position, velocity, effort))
        if kind == "resent":
            self.truth_resent += 1
        elif kind == "duplicate":
            self.truth_duplicates += 1
        return kind == "filed"

    def add_reference(self, stamp: int, position: Sequence[float] | np.ndarray,
                      velocity: Sequence[float] | np.ndarray, acceleration: Sequence[float] | np.ndarray,
                      names: Sequence[str] = ()) -> bool:
        """File a reference point at ``stamp`` [ns] (``names``: its joints' order, ``()``: the samples'); True
        if filed, False if the stamp had one (ignored).

        Raises:
            ValueError: the three arrays are not 1-D of one length.
        """
        if stamp in self.references:
            return False
        self.references[stamp] = (_row(position, velocity, acceleration), tuple(names))
        return True

    def _reference_row(self, stamp: int, joints: Sequence[str]) -> np.ndarray:
        row, names = self.references[stamp]
        n = len(joints)
        if names and list(names) != list(joints):
            if not set(names) >= set(joints):
                raise ValueError(f"reference: joint names {list(names)} do not cover the joint_states joints "
                                 f"{list(joints)}")
            return row[:, [names.index(j) for j in joints]]
        return row if row.shape[1] == n else np.full((3, n), np.nan)

    def pair(self, joints: Sequence[str]) -> PairedSeries:
        """The samples paired with the reference point of their stamp, in stamp order.

        Args:
            joints: the samples' joint names; a reference point that names its joints is reordered to
                them, one of another length without names is NaN.

        Raises:
            ValueError: a paired reference point's joint names do not cover ``joints``.
        """
        n = len(joints)
        stamps = sorted(s for s in self.states if s in self.references)
        empty = np.empty((0, 3, n))
        states = np.array([self.states[s] for s in stamps]) if stamps else empty
        refs = np.array([self._reference_row(s, joints) for s in stamps]) if stamps else empty
        truth = None
        if stamps and all(s in self.truth and self.truth[s].shape[1] == n for s in stamps):
            rows = np.array([self.truth[s] for s in stamps])
            truth = (np.ascontiguousarray(rows[:, 0]), np.ascontiguousarray(rows[:, 1]),
                     np.ascontiguousarray(rows[:, 2]))
        q, v, tau, r, rv, ra = (np.ascontiguousarray(rows[:, i]) for rows in (states, refs) for i in range(3))
        return PairedSeries(stamps, np.asarray(stamps, dtype=float) / 1e9, q, v, tau, r, rv, ra, truth,
                            len(self.states) - len(stamps),
                            len(self.references) - len(stamps))

    def on_grid(self, stamps: Sequence[int], n: int) -> GridSeries:
        """The series at ``stamps`` [ns] (a run's sample grid), NaN where nothing was filed.

        Args:
            stamps: the grid's stamps; rows filed at other stamps are left out.
            n: the joints (the rows' length; reference points are taken in the samples' order).
        """
        index = {stamp: k for k, stamp in enumerate(stamps)}
        filed = {"state": self.states, "truth": self.truth,
                 "reference": {s: row for s, (row, _) in self.references.items()}}
        have = {key: np.zeros(len(stamps), dtype=bool) for key in filed}
        tables = {key: [np.full((len(stamps), n), np.nan) for _ in range(3)] for key in filed}
        for key, rows in filed.items():
            for stamp, row in rows.items():
                k = index.get(stamp)
                if k is not None:
                    for table, values in zip(tables[key], row, strict=True):
                        table[k] = values
                    have[key][k] = True
        return GridSeries(dict(zip(STATE_KEYS + REFERENCE_KEYS, tables["state"] + tables["reference"], strict=True)),
                          dict(zip(STATE_KEYS, tables["truth"], strict=True)),
                          have["state"], have["reference"], have["truth"])
