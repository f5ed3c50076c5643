"""The control laws by name: what ``controller_type`` may name, and how each is built (ROS-free).

Adding a law is one module (a subclass of :class:`~hydro_controller.base.Controller`, the one law
interface, implementing each of its members) and one line here, or one :func:`register_law` call.
The factory (:func:`~hydro_controller.factory.make_controller`) builds the named law and, where the
set-up asks for it, wraps it in the delay and valve compensation.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from hydro_controller.base import Controller
    from hydro_model.hydraulics import HydraulicModel
    from hydro_model.rigid_body import RigidBodyModel


@dataclass(frozen=True)
class LawInputs:
    """What a law's builder gets: its name, the parsed ``controller`` parameters, the joint count,
    the control period [s], and the nominal models (None for a law that does not need them)."""

    name: str
    params: dict[str, Any]
    n: int
    dt: float
    rigid_body: RigidBodyModel | None
    hydraulics: HydraulicModel | None


@dataclass(frozen=True)
class LawEntry:
    """How to build one law; ``needs_model``: it takes the nominal rigid body and hydraulics."""

    build: Callable[[LawInputs], Controller]
    needs_model: bool = True


def _backstepping(use_nn: bool, use_rise: bool) -> Callable[[LawInputs], Controller]:
    """The backstepping law of eqs. (29)-(33) with or without the networks and the RISE terms."""

    def build(inputs: LawInputs) -> Controller:
        from hydro_controller.backstepping import BacksteppingController

        assert inputs.rigid_body is not None and inputs.hydraulics is not None
        return BacksteppingController(inputs.name, inputs.params, inputs.rigid_body, inputs.hydraulics, inputs.dt,
                                      use_nn, use_rise)

    return build


def _pid(inputs: LawInputs) -> Controller:
    from hydro_controller.pid import PidController

    return PidController(inputs.params, inputs.n, inputs.dt)


#: Every law by its ``controller_type``, in the order the tools list them.
LAWS: dict[str, LawEntry] = {
    "mrbfnn_rise": LawEntry(_backstepping(True, True)),  # C1
    "feedback_linearization": LawEntry(_backstepping(False, False)),  # C2
    "rise_only": LawEntry(_backstepping(False, True)),
    "nn_only": LawEntry(_backstepping(True, False)),
    "pid": LawEntry(_pid, needs_model=False),
}


def register_law(name: str, entry: LawEntry) -> None:
    """Add a law under ``name`` (``controller_type: name`` then builds it).

    Raises:
        ValueError: ``name`` is taken or not a plain identifier.
    """
    if not name.isidentifier():
        raise ValueError(f"a law's name is an identifier (letters, digits, _), got {name!r}")
    if name in LAWS:
        raise ValueError(f"a law named {name!r} exists already")
    LAWS[name] = entry


def law_names() -> tuple[str, ...]:
    """The names ``controller_type`` may take now."""
    return tuple(LAWS)
