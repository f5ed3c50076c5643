"""No non-finite or absurd value enters a law's state (issue 8, item 4): such an update is rejected, the state kept.

The laws are fed directly (the node's input bounds bypassed, as a bug upstream or a value inside
the bounds that still blows up would): sequences of updates near rest, some with an entry replaced
by 1e308, -1e308, NaN, inf or 1e30. After every update either the law's whole state (integrals,
network weights, estimates, filters, sample clock) is finite and within ``ABSURD``, or the update
raised :class:`RejectedUpdateError` and the state is bit for bit what it was. And a law that saw the
rejected updates answers every later update exactly as a twin that never saw them.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hydro_common.params_file import node_params, read_params_file
from hydro_common.signals import Measurement
from hydro_controller.base import ABSURD, RejectedUpdateError
from hydro_controller.factory import make_controller
from hydro_model.trajectories import ReferenceSample
from ros_helpers import CONFIG

N = 3
DT = 1e-3
POISON = (1e308, -1e308, float("nan"), float("inf"), -float("inf"), 1e30)
FIELDS = ("q", "v", "p1", "p2", "x", "xd", "xdd", "xddd")


def law(kind: str) -> Any:
    values = node_params(read_params_file(CONFIG), "controller")
    return make_controller({**values, "timing.actuation_delay": 0.0, "valve.time_constant": [0.0] * N}, kind)


LAWS = {kind: law(kind) for kind in ("mrbfnn_rise", "pid")}
TWINS = {kind: law(kind) for kind in LAWS}


def state(c: Any) -> list[Any]:
    """Every piece of the law's state, copied."""
    if hasattr(c, "integrals"):
        parts = [c.integrals, c.w1.W, c.w2.W, c.delta_t1_hat, c._a_filtered, c._v_prev]
    else:
        parts = [c.integral]
    return [None if p is None else np.array(p, copy=True) for p in parts] + [c.clock.previous, c.clock.gap]


def same(a: list[Any], b: list[Any]) -> bool:
    return all((x is None and y is None) or (isinstance(x, np.ndarray) and np.array_equal(x, y, equal_nan=True))
               or x == y for x, y in zip(a, b, strict=True))


def finite_and_sane(s: list[Any]) -> bool:
    return all(p is None or not isinstance(p, np.ndarray) or bool(np.abs(p).max() <= ABSURD) for p in s)


def inputs(k: int, poison: dict[str, tuple[int, float]]) -> tuple[Measurement, ReferenceSample]:
    """A sample near rest at step ``k``, with ``poison`` (field -> (joint, value)) put in."""
    f = {"q": np.full(N, 0.01 * np.sin(k)), "v": np.full(N, 0.02), "p1": np.full(N, 9e6), "p2": np.full(N, 8e6),
         "x": np.full(N, 0.01), "xd": np.zeros(N), "xdd": np.zeros(N), "xddd": np.zeros(N)}
    for name, (joint, value) in poison.items():
        f[name][joint] = value
    zero = np.zeros(N)
    return (Measurement(f["q"], f["v"], zero, f["p1"], f["p2"]),
            ReferenceSample(f["x"], f["xd"], f["xdd"], f["xddd"]))


poisons = st.dictionaries(st.sampled_from(FIELDS), st.tuples(st.integers(0, N - 1), st.sampled_from(POISON)),
                          max_size=2)


@pytest.mark.parametrize("kind", sorted(LAWS))
@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(sequence=st.lists(poisons, min_size=2, max_size=12))
def test_rejected_updates_keep_the_state(kind: str, sequence: list[dict[str, tuple[int, float]]]) -> None:
    c, twin = LAWS[kind], TWINS[kind]
    c.reset()
    twin.reset()
    with np.errstate(all="ignore"):
        for k, poison in enumerate(sequence):
            measurement, reference = inputs(k, poison)
            before = state(c)
            try:
                u = c.update(k * DT, measurement, reference)
            except RejectedUpdateError:
                assert same(state(c), before), f"step {k}: a rejected update changed the state ({poison})"
                continue
            after = state(c)
            assert finite_and_sane(after), f"step {k}: {poison} left a non-finite or absurd state {after}"
            assert np.all(np.abs(u) <= 1.0)
            assert np.array_equal(twin.update(k * DT, measurement, reference), u), f"step {k}: twin differs"
        # a clean sample afterwards: the same command as the twin that never saw the rejected updates
        measurement, reference = inputs(len(sequence), {})
        assert np.array_equal(c.update(len(sequence) * DT, measurement, reference),
                              twin.update(len(sequence) * DT, measurement, reference))
        assert same(state(c), state(twin))


@pytest.mark.parametrize("kind", sorted(LAWS))
def test_a_1e308_reference_is_rejected_and_control_goes_on(kind: str) -> None:
    """The issue's case: reference points of 1e308 poisoned the controller for the rest of the run."""
    c = LAWS[kind]
    c.reset()
    with np.errstate(all="ignore"):
        c.update(0.0, *inputs(0, {}))
        kept = state(c)
        with pytest.raises(RejectedUpdateError, match="rejected, state kept"):
            c.update(DT, *inputs(1, {"x": (0, 1e308), "xd": (1, 1e308)}))
        assert same(state(c), kept)
        u = c.update(2 * DT, *inputs(2, {}))
    assert np.all(np.isfinite(u)) and finite_and_sane(state(c))
