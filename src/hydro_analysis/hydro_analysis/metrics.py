"""Tracking metrics in the schema every tool of the stack writes (``metrics.json``)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

#: Start-up phase of eq. (44): the ramp ``1 - exp(-0.01 t^3)`` is over by about 7 s (docs/model.md §9).
STARTUP_END_S = 7.0


def tracking_metrics(controller: str, t: np.ndarray, position: np.ndarray, reference: np.ndarray,
                     joint_names: list[str], startup_end: float = STARTUP_END_S) -> dict[str, Any]:
    """Metrics of one run: per joint RMS and max |error| [rad], overall, during and after start-up.

    ``t`` [s] ``(N,)``; ``position``, ``reference`` [rad] ``(N, n)``.
    """
    t = np.asarray(t, dtype=float)
    err = np.asarray(position, dtype=float) - np.asarray(reference, dtype=float)
    after = t >= startup_end
    during = ~after
    joints = []
    for j, name in enumerate(joint_names):
        e = err[:, j]
        joints.append({
            "name": name,
            "rms": _rms(e),
            "max_abs": float(np.max(np.abs(e))) if e.size else float("nan"),
            "rms_startup": _rms(e[during]),
            "rms_after_startup": _rms(e[after]),
            "max_abs_after_startup": float(np.max(np.abs(e[after]))) if after.any() else float("nan"),
        })
    duration = float(t[-1] - t[0]) if t.size > 1 else 0.0
    return {"controller": controller, "duration_s": duration, "samples": int(t.size),
            "startup_end_s": startup_end, "joints": joints}


def _rms(e: np.ndarray) -> float:
    return float(np.sqrt(np.mean(e * e))) if e.size else float("nan")


def write_metrics(path: str | Path, metrics: dict[str, Any]) -> None:
    """Write ``metrics.json`` (indented, finite numbers)."""
    Path(path).write_text(json.dumps(metrics, indent=2) + "\n")


def format_table(runs: list[dict[str, Any]]) -> str:
    """A Markdown table: one row per run, RMS after start-up and during start-up per joint [mrad]."""
    names = [j["name"] for j in runs[0]["joints"]]
    head = "| controller | " + " | ".join(f"{n} RMS | {n} start-up RMS | {n} max" for n in names) + " |"
    sep = "|---" * (1 + 3 * len(names)) + "|"
    rows = [head, sep]
    for r in runs:
        cells = []
        for j in r["joints"]:
            cells += [f"{1e3 * j['rms_after_startup']:.3f}", f"{1e3 * j['rms_startup']:.3f}",
                      f"{1e3 * j['max_abs']:.3f}"]
        rows.append(f"| {r['controller']} | " + " | ".join(cells) + " |")
    return "\n".join(rows) + "\n\n(errors in mrad; RMS after start-up is for t >= 7 s)"
