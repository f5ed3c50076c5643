"""hydro_common.series: a run's samples and reference points by stamp, the duplicate rule, the pairing."""

from __future__ import annotations

import numpy as np
import pytest

from hydro_common.series import RunSeries

JOINTS = ["joint1", "joint2"]


def _sample(x: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return np.array([x, x + 1.0]), np.array([0.0, np.nan]), np.array([-x, 2.0])


def test_a_second_sample_of_a_stamp_is_resent_when_equal_else_a_duplicate_and_the_first_is_kept() -> None:
    s = RunSeries()
    assert s.add_state(10, *_sample(1.0))
    assert not s.add_state(10, *_sample(1.0))  # the same values, NaN equal to NaN
    assert not s.add_state(10, *_sample(5.0))
    assert not s.add_state(10, *_sample(1.0))
    assert (s.resent, s.duplicates) == (2, 1)
    assert np.array_equal(s.states[10][0], [1.0, 2.0])
    assert s.add_truth(10, *_sample(3.0)) and not s.add_truth(10, *_sample(3.0)) and not s.add_truth(10, *_sample(4.0))
    assert (s.truth_resent, s.truth_duplicates) == (1, 1) and (s.resent, s.duplicates) == (2, 1)
    assert s.add_reference(10, [1.0, 1.0], [0.0, 0.0], [0.0, 0.0])
    assert not s.add_reference(10, [9.0, 9.0], [0.0, 0.0], [0.0, 0.0])
    assert np.array_equal(s.references[10][0][0], [1.0, 1.0])


def test_pairing_by_stamp_counts_the_unpaired_and_reorders_named_references() -> None:
    s = RunSeries()
    for stamp in (3_000_000, 1_000_000, 2_000_000, 4_000_000):
        s.add_state(stamp, *_sample(stamp / 1e6))
    s.add_reference(1_000_000, [1.0, 2.0], [3.0, 4.0], [5.0, 6.0])
    s.add_reference(2_000_000, [20.0, 10.0], [0.0, 0.0], [0.0, 0.0], names=["joint2", "joint1"])
    s.add_reference(3_000_000, [1.0, 2.0, 3.0], [1.0, 2.0, 3.0], [1.0, 2.0, 3.0])  # no names, other length
    s.add_reference(9_000_000, [0.0, 0.0], [0.0, 0.0], [0.0, 0.0])
    p = s.pair(JOINTS)
    assert p.stamps == [1_000_000, 2_000_000, 3_000_000] and np.array_equal(p.t, [1e-3, 2e-3, 3e-3])
    assert (p.unpaired, p.unused_references) == (1, 1)
    assert np.array_equal(p.position, [[1.0, 2.0], [2.0, 3.0], [3.0, 4.0]])
    assert np.array_equal(p.effort[:, 0], [-1.0, -2.0, -3.0])
    assert np.array_equal(p.reference[:2], [[1.0, 2.0], [10.0, 20.0]]) and np.isnan(p.reference[2]).all()
    assert np.array_equal(p.reference_acceleration[0], [5.0, 6.0])
    assert p.truth is None  # no truth for the paired stamps
    for stamp in p.stamps:
        s.add_truth(stamp, *_sample(-1.0))
    truth = s.pair(JOINTS).truth
    assert truth is not None and np.array_equal(truth[0], np.tile([-1.0, 0.0], (3, 1)))
    s.add_reference(4_000_000, [0.0], [0.0], [0.0], names=["joint1"])
    with pytest.raises(ValueError, match="do not cover"):
        s.pair(JOINTS)


def test_on_a_grid_the_series_are_nan_where_nothing_was_filed() -> None:
    s = RunSeries()
    s.add_state(0, *_sample(1.0))
    s.add_state(2, *_sample(2.0))
    s.add_state(7, *_sample(7.0))  # off the grid: left out
    s.add_reference(2, [1.0, 2.0], [0.0, 0.0], [0.0, 0.0])
    g = s.on_grid([0, 1, 2], 2)
    assert g.have_state.tolist() == [True, False, True] and g.have_reference.tolist() == [False, False, True]
    assert not g.have_truth.any() and np.isnan(g.truth["position"]).all()
    assert np.array_equal(g.series["position"][[0, 2]], [[1.0, 2.0], [2.0, 3.0]])
    assert np.isnan(g.series["position"][1]).all() and np.isnan(g.series["reference"][:2]).all()
    assert set(g.series) == {"position", "velocity", "effort", "reference", "reference_velocity",
                             "reference_acceleration"}


def test_a_sample_of_ragged_arrays_is_refused() -> None:
    with pytest.raises(ValueError):
        RunSeries().add_state(0, [1.0, 2.0], [1.0], [1.0, 2.0])
