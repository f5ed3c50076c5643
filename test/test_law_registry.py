"""A law added to the registry runs as the built-in ones do: by name, alone or compensated."""

from __future__ import annotations

import inspect
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from minimal_law import Proportional

from conftest import PAPER_CONFIG
from hydro_analysis.sim import simulate
from hydro_common.errors import ConfigError
from hydro_common.params_file import node_params, read_params_file
from hydro_common.signals import Measurement
from hydro_controller import fast_compensation
from hydro_controller.answer_timing import AnswerTiming, warm_up
from hydro_controller.base import Controller
from hydro_controller.compensation import CompensatedController
from hydro_controller.factory import make_controller
from hydro_controller.registry import LAWS, LawEntry, register_law
from hydro_controller.run_follow import RunFollower
from hydro_model.trajectories import ReferenceSample
from hydro_ros.cdr import ValveStatesCodec

PACKAGE = Path(__file__).resolve().parents[1] / "src" / "hydro_controller" / "hydro_controller"
#: The interface's members: its declared flags (data) and its abstract methods and properties.
FLAGS = tuple(name for name in Controller.__annotations__ if name != "name")
MEMBERS = ("name", *FLAGS, *sorted(Controller.__abstractmethods__))


@pytest.fixture
def proportional() -> Iterator[str]:
    register_law("proportional", LawEntry(Proportional, needs_model=False))
    try:
        yield "proportional"
    finally:
        del LAWS["proportional"]


def test_a_registered_law_is_built_by_name_and_closes_the_loop(proportional: str) -> None:
    values = node_params(read_params_file(PAPER_CONFIG), "controller")
    law = make_controller(values, proportional)
    assert isinstance(law, Proportional) and law.name == proportional
    run = simulate(PAPER_CONFIG, proportional, 8.0, engine="auto")
    assert run.engine.startswith("reference") and proportional in run.engine  # the compiled engine names it
    rms = [j["rms_after_startup"] for j in run.metrics()["joints"]]
    # rad: with feedforward a P law follows the sine on the cylinders; the motor, without an integral
    # against the 50 N*m offset and the payload, stays below the 0.25 rad amplitude
    assert all(np.isfinite(rms)) and rms[0] < 0.25 and max(rms[1:]) < 0.01, rms
    assert "signal.z1" in run.series


def test_a_registered_law_is_compensated_like_the_built_in_ones(proportional: str) -> None:
    values = {**node_params(read_params_file(PAPER_CONFIG), "controller"), "timing.actuation_delay": 0.001}
    law = make_controller(values, proportional)
    assert isinstance(law, CompensatedController) and isinstance(law.inner, Proportional)
    # each member of the interface on purpose: the law's own forwarded, the wrapper's answered
    assert not law.has_lumped_estimates and not law.takes_sample_age and law.signal_array is None
    assert np.array_equal(law.gain("kp"), law.inner.gain("kp"))
    assert all(np.array_equal(e, np.zeros(3)) for e in law.lumped_estimates())
    with pytest.raises(ConfigError, match="no run-time gains"):
        law.set_gains({"pid.kp": [1.0, 1.0, 1.0]})
    assert fast_compensation.unsupported(law) == f"the compensated {proportional} controller"
    state, ref = _rest(), ReferenceSample(np.full(3, 0.01), np.zeros(3), np.zeros(3), np.zeros(3))
    law.start_bumpless(0.0, state, ref, None, np.zeros(3))  # the law's no-op, the commands in flight forgotten
    law.set_sample_age(0.002)
    u = law.update(0.0, state, ref)
    assert np.all(np.isfinite(u)) and set(law.signals) == {"z1"}
    run = simulate(PAPER_CONFIG, proportional, 1.0, overrides={"controller": {"timing.actuation_delay": 0.001}},
                   engine="auto")
    assert run.engine.startswith("reference") and f"compensated {proportional}" in run.engine


def _rest() -> Measurement:
    z = np.zeros(3)
    return Measurement(z, z, z, np.full(3, 5e6), np.full(3, 5e6))


def _defined_by_the_law(law: Any, member: str) -> bool:
    """``member`` is the law's own (its class's, a base's other than the interface, or the instance's)."""
    owners = [k for k in type(law).__mro__ if member in vars(k)]
    return member in vars(law) or bool(owners and owners[0] is not Controller and owners[0] is not object)


@pytest.mark.parametrize("kind", ["mrbfnn_rise", "feedback_linearization", "rise_only", "nn_only", "pid",
                                  "proportional"])
@pytest.mark.parametrize("compensated", [False, True])
def test_every_law_implements_the_whole_interface_itself(proportional: str, kind: str, compensated: bool) -> None:
    values = node_params(read_params_file(PAPER_CONFIG), "controller")
    if compensated:
        values = {**values, "timing.actuation_delay": 0.001}
    law = make_controller(values, kind)
    assert isinstance(law, CompensatedController) == compensated
    missing = [m for m in MEMBERS if not _defined_by_the_law(law, m)]
    assert not missing, f"{type(law).__name__} leaves {missing} to the interface"
    assert all(type(getattr(law, flag)) is bool for flag in FLAGS)
    assert law.name == kind


def test_the_interface_documents_every_member() -> None:
    for member in MEMBERS[len(FLAGS) + 1:]:
        assert inspect.getdoc(inspect.getattr_static(Controller, member)), member
    source = inspect.getsource(Controller)
    for flag in ("name", *FLAGS):
        assert re.search(rf"#: .*\n(    #: .*\n)*    {flag}: ", source), f"{flag} has no #: comment"


def test_a_minimal_law_runs_through_the_host_side_helpers(proportional: str) -> None:
    values = node_params(read_params_file(PAPER_CONFIG), "controller")
    law = make_controller(values, proportional)
    assert isinstance(law, Proportional)
    assert AnswerTiming(True, (), law, 0.01, 0.001).set_age is None  # takes_sample_age False
    failures: list[str] = []
    warm_up(law, 3, 5e6, failures.append)
    assert not failures and law.signals == {}  # updated, then reset
    follow = RunFollower.from_params({"recovery.gap": 0.1, "recovery.join_time": 0.5, "recovery.max_velocity": 0.5,
                                      "recovery.max_acceleration": 2.0, "stamp_tolerance": 0.00025,
                                      "max_stamp_lead": 1.0, "max_clock_offset": 0.005}, 1000.0, True,
                                     ValveStatesCodec(["a", "b", "c"]), lambda _line: None)
    ref = ReferenceSample(np.full(3, 0.2), np.zeros(3), np.zeros(3), np.zeros(3))
    joined = follow.reference_for(2_000_000_000, 2.0, _rest(), ref, None, None, law)  # mid-run: a rejoin
    assert joined is not None and follow.rejoins == {"start": 1} and np.allclose(joined.position, 0.0)
    compensated = make_controller({**values, "timing.actuation_delay": 0.001}, proportional, wall_time=True)
    assert compensated.takes_sample_age and compensated.compiled_updates  # measured delay, on the wall clock
    warm_up(compensated, 3, 5e6, failures.append)  # the compiled law covers no such law: the reference path
    assert not failures and compensated.signals == {}
    assert AnswerTiming(True, (), compensated, 0.01, 0.001).set_age is not None


def test_the_host_side_modules_probe_no_law() -> None:
    """The host calls the interface and reads its flags: no isinstance, getattr or hasattr on a law."""
    probing = re.compile(r"\b(isinstance|getattr|hasattr)\(")
    on_a_law = re.compile(r"\b(isinstance|getattr|hasattr)\(\s*(self\.)?_?(law|inner|controller|ctrl)\b")
    law_side = {"answer_timing.py", "run_follow.py", "compensation.py", "fast.py", "fast_compensation.py",
                "factory.py", "registry.py", "base.py", "backstepping.py", "pid.py"}
    for module in sorted(PACKAGE.glob("*.py")):
        text = module.read_text()
        pattern = probing if module.name in law_side else on_a_law
        hits = [line.strip() for line in text.splitlines() if pattern.search(line)]
        assert not hits, f"{module.name}: {hits}"


def test_an_unknown_law_names_the_registered_ones_and_a_name_is_taken_once(proportional: str) -> None:
    values = node_params(read_params_file(PAPER_CONFIG), "controller")
    with pytest.raises(ConfigError, match=r"controller_type.*proportional"):
        make_controller(values, "no_such_law")
    with pytest.raises(ValueError, match="exists already"):
        register_law(proportional, LawEntry(Proportional, needs_model=False))
    with pytest.raises(ValueError, match="identifier"):
        register_law("not a name", LawEntry(Proportional, needs_model=False))
