"""Metrics of a recorded run: the ``metrics.json`` schema of ``hydro-sim`` plus reversals and start-up.

:func:`run_metrics` starts from :func:`hydro_analysis.metrics.tracking_metrics` on the paired
series (so a bag of a run gives ``hydro-sim``'s numbers for it) and adds, per joint:

* ``max_abs_startup`` [rad]: max |error| during start-up (``t < startup_end_s``);
* ``reversals``: one entry per velocity reversal of the reference -- a sign change of
  ``x1d_dot``, ignoring samples with ``|x1d_dot|`` below 1e-3 of its peak -- with ``t`` [s] (linear
  interpolation of the zero crossing), ``error`` [rad] (the error interpolated at ``t``) and
  ``peak_abs`` [rad] (max |error| over the ``REVERSAL_WINDOW_S`` after it, where friction shows);
* ``max_abs_at_reversal``, ``rms_at_reversal`` [rad] over the reversals' ``error``;

and per run: ``bag``, ``bag_name``, ``controller_source``, ``cut_short`` (the truncation note or
``null``), ``unpaired_samples`` (``joint_states`` samples without a ``reference`` of their stamp),
``unused_references`` (reference points without a sample, e.g. published ahead), ``message_counts``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from hydro_analysis.bagseries import BagRun
from hydro_analysis.metrics import STARTUP_END_S, tracking_metrics

#: Window after a reversal in which ``peak_abs`` is taken [s].
REVERSAL_WINDOW_S = 0.5
#: Velocities below this fraction of the joint's peak |x1d_dot| count as zero (no spurious reversals).
REVERSAL_DEADBAND = 1e-3


def velocity_reversals(t: np.ndarray, velocity: np.ndarray, deadband: float = REVERSAL_DEADBAND) -> list[float]:
    """Times [s] at which ``velocity`` ``(N,)`` changes sign (outside the dead band), interpolated."""
    v = np.asarray(velocity, dtype=float)
    finite = np.isfinite(v)
    if not finite.any():
        return []
    threshold = deadband * float(np.max(np.abs(v[finite])))
    times: list[float] = []
    last: int | None = None  # index of the last sample outside the dead band
    for i in np.flatnonzero(finite & (np.abs(v) > threshold)):
        if last is not None and np.sign(v[i]) != np.sign(v[last]):
            seg = np.where(np.isfinite(v[last:i + 1]), v[last:i + 1], 0.0)
            j = last + int(np.flatnonzero(np.sign(seg) != np.sign(v[last]))[0])  # first sample past the crossing
            a, b = v[j - 1], seg[j - last]
            frac = 0.0 if b == a else float(np.clip(a / (a - b), 0.0, 1.0))
            times.append(float(t[j - 1] + frac * (t[j] - t[j - 1])))
        last = int(i)
    return times


def reversal_errors(t: np.ndarray, error: np.ndarray, reversals: list[float],
                    window: float = REVERSAL_WINDOW_S) -> list[dict[str, float]]:
    """Per reversal time: ``t``, ``error`` at it (interpolated) and ``peak_abs`` over ``window`` after it."""
    out = []
    for tr in reversals:
        after = (t >= tr) & (t <= tr + window)
        out.append({"t": tr, "error": float(np.interp(tr, t, error)),
                    "peak_abs": float(np.max(np.abs(error[after]))) if after.any() else float("nan")})
    return out


def _reference_velocity(run: BagRun) -> np.ndarray:
    v = run.reference_velocity
    if np.isfinite(v).all() or run.t.size < 2:
        return v
    gradient: np.ndarray = np.gradient(run.reference, run.t, axis=0)
    return gradient


def run_metrics(run: BagRun, startup_end: float = STARTUP_END_S) -> dict[str, Any]:
    """The metrics entry of ``run`` (see the module doc)."""
    base = tracking_metrics(run.controller, run.t, run.position, run.reference, run.joint_names, startup_end)
    err = run.position - run.reference
    during = run.t < startup_end
    velocity = _reference_velocity(run)
    for j, joint in enumerate(base["joints"]):
        e = err[:, j]
        joint["max_abs_startup"] = float(np.max(np.abs(e[during]))) if during.any() else float("nan")
        revs = reversal_errors(run.t, e, velocity_reversals(run.t, velocity[:, j]))
        joint["reversals"] = revs
        at = np.array([r["error"] for r in revs])
        joint["max_abs_at_reversal"] = float(np.max(np.abs(at))) if at.size else float("nan")
        joint["rms_at_reversal"] = float(np.sqrt(np.mean(at * at))) if at.size else float("nan")
    base.update({"bag": run.bag, "bag_name": run.name, "controller_source": run.controller_source,
                 "cut_short": run.truncation, "unpaired_samples": run.unpaired,
                 "unused_references": run.unused_references,
                 "message_counts": dict(run.counts)})
    return base
