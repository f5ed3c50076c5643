"""What a ``hydro-stack`` run gave, and the files it writes: metrics.json, timeseries.npz, run.json."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hydro_analysis.metrics import tracking_metrics, write_metrics


@dataclass
class StackResult:
    """What a run gave: the monitor's series and the statistics of the loop."""

    controller: str
    mode: str
    joint_names: list[str]
    t: np.ndarray
    series: dict[str, np.ndarray]
    valid: np.ndarray  # samples with both a state and a reference
    exit_codes: dict[str, int]
    run: dict[str, Any]

    def metrics(self) -> dict[str, Any]:
        """``metrics.json`` as ``hydro-sim`` writes it, from the samples the monitor received."""
        v = self.valid
        return tracking_metrics(self.controller, self.t[v], self.series["position"][v],
                                self.series["reference"][v], self.joint_names)

    @property
    def ok(self) -> bool:
        return all(code == 0 for code in self.exit_codes.values()) and not self.run.get("error")

    def save(self, out: Path) -> None:
        out.mkdir(parents=True, exist_ok=True)
        if self.run.get("measured", True):  # the host of the plant measures; another only runs its nodes
            write_metrics(out / "metrics.json", self.metrics())
            arrays: dict[str, Any] = {"t": self.t, "joint_names": np.array(self.joint_names), "valid": self.valid,
                                      **self.series}
            np.savez_compressed(out / "timeseries.npz", **arrays)
        (out / "run.json").write_text(json.dumps(self.run, indent=2, default=str) + "\n")
