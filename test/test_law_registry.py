"""A law added to the registry runs as the built-in ones do: by name, alone or compensated."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest

from conftest import PAPER_CONFIG
from hydro_analysis.sim import simulate
from hydro_common.errors import ConfigError
from hydro_common.params_file import node_params, read_params_file
from hydro_common.signals import Measurement, ValveState
from hydro_controller.compensation import CompensatedController
from hydro_controller.factory import make_controller
from hydro_controller.registry import LAWS, LawEntry, LawInputs, register_law
from hydro_model.trajectories import ReferenceSample


class Proportional:
    """A small law for the test: ``u = k (x1d - y) + v x1d_dot`` per joint, saturated."""

    uses_valve_states = False

    def __init__(self, inputs: LawInputs) -> None:
        self.name = inputs.name
        self.gain = np.asarray(inputs.params["pid.kp"], dtype=float)
        self.feedforward = np.asarray(inputs.params["pid.velocity_feedforward"], dtype=float)
        self.signals: dict[str, np.ndarray] = {}

    def update(self, t: float, state: Measurement, reference: ReferenceSample,
               valves: ValveState | None = None) -> np.ndarray:
        error = reference.position - state.position
        self.signals = {"z1": -error}
        command: np.ndarray = np.clip(self.gain * error + self.feedforward * reference.velocity, -1.0, 1.0)
        return command

    def reset(self) -> None:
        self.signals = {}

    def set_gains(self, values: dict[str, Any]) -> None:
        raise ConfigError(next(iter(values)), "the proportional law has no run-time gains")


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


def test_an_unknown_law_names_the_registered_ones_and_a_name_is_taken_once(proportional: str) -> None:
    values = node_params(read_params_file(PAPER_CONFIG), "controller")
    with pytest.raises(ConfigError, match=r"controller_type.*proportional"):
        make_controller(values, "no_such_law")
    with pytest.raises(ValueError, match="exists already"):
        register_law(proportional, LawEntry(Proportional, needs_model=False))
    with pytest.raises(ValueError, match="identifier"):
        register_law("not a name", LawEntry(Proportional, needs_model=False))
