"""A law with the law interface and nothing more: what the host may rely on, for the tests."""

from __future__ import annotations

from typing import Any

import numpy as np

from hydro_common.errors import ConfigError
from hydro_common.signals import Measurement, ValveState
from hydro_controller.base import Controller
from hydro_controller.registry import LawInputs
from hydro_model.trajectories import ReferenceSample


class Proportional(Controller):
    """``u = kp (x1d - y) + kv x1d_dot`` per joint, saturated: no ability beyond the interface's no-ops."""

    uses_valve_states = False
    takes_sample_age = False
    paced_by_host = False
    has_lumped_estimates = False
    compiled_updates = False

    def __init__(self, inputs: LawInputs) -> None:
        self.name = inputs.name
        self.n = inputs.n
        self.kp = np.asarray(inputs.params["pid.kp"], dtype=float)
        self.kv = np.asarray(inputs.params["pid.velocity_feedforward"], dtype=float)
        self._signals: dict[str, np.ndarray] = {}

    @property
    def signals(self) -> dict[str, np.ndarray]:
        """``z1``, the tracking error [rad]."""
        return self._signals

    @property
    def signal_array(self) -> None:
        """None: by name only."""
        return None

    def update(self, t: float, state: Measurement, reference: ReferenceSample,
               valves: ValveState | None = None) -> np.ndarray:
        """The saturated command."""
        error = reference.position - state.position
        self._signals = {"z1": -error}
        command: np.ndarray = np.clip(self.kp * error + self.kv * reference.velocity, -1.0, 1.0)
        return command

    def reset(self) -> None:
        """No state but the signals."""
        self._signals = {}

    def start_bumpless(self, t: float, state: Measurement, reference: ReferenceSample,
                       valves: ValveState | None, command: np.ndarray) -> None:
        """A no-op: nothing integrates."""

    def set_sample_age(self, age: float) -> None:
        """A no-op: no delay measured."""

    def lumped_estimates(self) -> tuple[np.ndarray, np.ndarray]:
        """Zeros: no estimates."""
        return np.zeros(self.n), np.zeros(self.n)

    def pace(self, interval: float) -> tuple[float, float]:
        """A no-op: the gains act as set."""
        return (interval, 1.0)

    def unpace(self, before: tuple[float, float]) -> None:
        """A no-op."""

    @property
    def gain_scale(self) -> float:
        """1.0: the gains act as set."""
        return 1.0

    def gain(self, name: str) -> np.ndarray:
        """``kp`` [1/rad] or ``velocity_feedforward`` [s/rad]."""
        values = {"kp": self.kp, "velocity_feedforward": self.kv}
        if name not in values:
            raise ValueError(f"no gain {name!r}")
        return values[name].copy()

    def set_gains(self, values: dict[str, Any]) -> None:
        """None at run time."""
        raise ConfigError(next(iter(values)), "the proportional law has no run-time gains")

    def state_arrays(self) -> None:
        """None: no compiled kernel."""
        return None


def minimal_law(n: int = 3, name: str = "proportional") -> Proportional:
    """A :class:`Proportional` without the registry (the host-side helpers' tests)."""
    params = {"pid.kp": np.full(n, 10.0), "pid.velocity_feedforward": np.full(n, 0.2)}
    return Proportional(LawInputs(name, params, n, 1e-3, None, None))
