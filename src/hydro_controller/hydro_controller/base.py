"""The controller interface and the parameters every controller shares."""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np

from hydro_common.signals import Measurement
from hydro_model.trajectories import ReferenceSample


class Controller(Protocol):
    """A plain controller class, as in ros2_controllers: ROS only moves data in and out.

    ``update`` returns the valve command (normalised spool position, -1..1, one per joint) for
    the measurement ``state`` at time ``t`` [s]; it is called once per control period ``dt``.
    After a call, ``signals`` holds the internal signals of that update, one array per name.
    """

    name: str

    @property
    def signals(self) -> dict[str, np.ndarray]: ...

    def update(self, t: float, state: Measurement, reference: ReferenceSample) -> np.ndarray: ...

    def reset(self) -> None: ...

    def set_gains(self, values: dict[str, Any]) -> None: ...


@runtime_checkable
class PackedSignals(Protocol):
    """A controller that also exposes its signals as one ``(len(signals), n)`` array (a view)."""

    @property
    def signal_array(self) -> np.ndarray: ...
