"""``hydro-robustness``: the controllers on a real loop -- delay, valve dynamics, sensors, realtime.

One row per loop condition, one column per controller, each cell the RMS error after start-up
per joint [mrad] of the paper scenario. The rows:

* ``ideal``: today's plant (proportional valves, no delay, perfect sensors);
* ``delay 0.5 / 1 / 2 ms``: ``plant: actuation.delay``; compensated with
  ``controller: timing.actuation_delay`` equal to it;
* ``valve 2 / 5 / 10 ms``: a first-order spool lag ``plant: valve.time_constant``; compensated with
  the nominal lag 30 % too slow, the measured spool (``valve_states.use``) and a 1 ms ``y_ddot``
  filter (docs/robustness.md);
* ``sensors``: the issue's sensors (angle resolution 2 pi / 2^20 rad, noise 1e-5 rad, 1e-3 rad/s,
  0.05 MPa); compensated with the state filter (``controller: state_filter.*_noise`` set to the
  sensors' noise: a Kalman filter on the nominal model) and the bandwidth those sensors afford
  (:data:`SENSOR_GAINS`; docs/robustness.md);
* ``realtime``: ``hydro-stack --mode realtime`` (separate processes, default scheduler); compensated
  with the controller's own realtime settings (each command's delay measured, ``y_ddot`` from the
  nominal model: ``timing.delay_source``, ``acceleration.realtime_source``), or with a nominal
  ``timing.actuation_delay`` = ``--realtime-delay`` if given; uncompensated (:data:`REALTIME_UNCOMPENSATED`)
  the lockstep law on the wall clock: no delay, the differentiated ``y_ddot``;
* ``all together``: 1 ms delay, 5 ms valves and the sensors, with every compensation (delay, valve,
  sensors).

``--uncompensated`` adds each row with the controller's default (no compensation) for comparison.
``--rows`` picks rows by name; ``--figure PATH`` plots C1's tracking error in the compensated
realtime run against ``hydro-sim`` with ``actuation.delay`` equal to that run's median
command arrival (the plant's ``command_arrival_p50_us``), with the same controller.
The README's table comes from ``hydro-robustness --config config/wrist_3dof.yaml --duration 20
--out out/robustness``. The second table is the valve command's RMS content above 50 Hz
(fraction of full spool travel, after start-up), with and without sensor noise. ``--set
NODE.NAME=VALUE`` replaces a parameter of the params file in every row (e.g. the networks'
``controller.nn1.gamma``, docs/robustness.md).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from hydro_analysis.campaign import params_file_text
from hydro_analysis.metrics import STARTUP_END_S
from hydro_analysis.sim import ENGINES, simulate
from hydro_common.cli import console
from hydro_common.errors import HydroError
from hydro_common.params_file import add_override_argument, read_params_file, read_with_overrides

CONTROLLERS = ("mrbfnn_rise", "feedback_linearization", "pid", "rise_only", "nn_only")
LABELS = {"mrbfnn_rise": "C1", "feedback_linearization": "C2", "pid": "PID", "rise_only": "rise_only",
          "nn_only": "nn_only"}
#: The issue's sensors, per joint.
SENSORS = {"sensors.position_resolution": 2 * np.pi / 2**20, "sensors.position_noise": 1e-5,
           "sensors.velocity_noise": 1e-3, "sensors.pressure_noise": 5e4}
#: The paper's C1 gains but ``k2`` halved on joints 1 and 2: with the state filter alone their valve
#: command still carries 0.028 / 0.027 of full travel above 50 Hz, with this 0.015 / 0.011
#: (docs/robustness.md). Per joint, for the paper's wrist.
SENSOR_GAINS = {"gains.k2": [250.0, 400.0, 500.0]}
#: Valve command content above this frequency counts as chatter [Hz].
CHATTER_HZ = 50.0


def _per_joint(values: dict[str, float], n: int) -> dict[str, Any]:
    return {k: [v] * n for k, v in values.items()}


def rows(n: int) -> dict[str, tuple[dict[str, Any], dict[str, Any]]]:
    """Row name -> (plant overrides, controller overrides of the compensation)."""
    out: dict[str, tuple[dict[str, Any], dict[str, Any]]] = {"ideal": ({}, {})}
    for d in (0.0005, 0.001, 0.002):
        out[f"delay {1e3 * d:g} ms"] = ({"actuation.delay": d}, {"timing.actuation_delay": d})
    for tau in (0.002, 0.005, 0.010):
        out[f"valve {1e3 * tau:g} ms"] = ({"valve.time_constant": [tau] * n}, valve_compensation(1.3 * tau, n))
    out["sensors"] = (_per_joint(SENSORS, n), sensor_compensation(n))
    out["realtime"] = ({}, {})
    out["all together"] = ({"actuation.delay": 0.001, "valve.time_constant": [0.005] * n, **_per_joint(SENSORS, n)},
                           {"timing.actuation_delay": 0.001, **valve_compensation(1.3 * 0.005, n),
                            **sensor_compensation(n)})
    return out


def state_filter(n: int) -> dict[str, Any]:
    """Controller settings of the state filter designed for the noise of :data:`SENSORS`."""
    return {"state_filter.position_noise": [SENSORS["sensors.position_noise"]] * n,
            "state_filter.velocity_noise": [SENSORS["sensors.velocity_noise"]] * n,
            "state_filter.pressure_noise": [SENSORS["sensors.pressure_noise"]] * n}


def sensor_compensation(n: int) -> dict[str, Any]:
    """Controller settings for the sensors of :data:`SENSORS`: the state filter, and on the paper's
    three joints :data:`SENSOR_GAINS`."""
    return {**state_filter(n), **(SENSOR_GAINS if n == 3 else {})}


def valve_compensation(nominal_tau: float, n: int) -> dict[str, Any]:
    """Controller settings that compensate a first-order valve of nominal lag ``nominal_tau`` [s]."""
    return {"valve.time_constant": [nominal_tau] * n, "valve_states.use": True,
            "acceleration.filter_time_constant": 0.001}


def chatter(t: np.ndarray, command: np.ndarray, cutoff_hz: float = CHATTER_HZ) -> np.ndarray:
    """RMS content of ``command`` ``(N, n)`` above ``cutoff_hz`` after start-up, per joint."""
    keep = t >= STARTUP_END_S
    x = command[keep] - command[keep].mean(axis=0)
    if x.shape[0] < 4:
        return np.full(command.shape[1], np.nan)
    spectrum = np.fft.rfft(x, axis=0)
    spectrum[np.fft.rfftfreq(x.shape[0], float(t[1] - t[0])) <= cutoff_hz] = 0.0
    high: np.ndarray = np.sqrt(np.mean(np.fft.irfft(spectrum, n=x.shape[0], axis=0) ** 2, axis=0))
    return high


def _cell(job: tuple[Config, str, str, dict[str, Any], dict[str, Any], float, str]) -> dict[str, Any]:
    config, row, kind, plant, controller, duration, engine = job
    try:
        run = simulate(config, kind, duration, overrides={"plant": plant, "controller": controller}, engine=engine)
    except HydroError as exc:
        return {"row": row, "controller": kind, "error": str(exc)}
    return {"row": row, "controller": kind,
            "rms": [j["rms_after_startup"] for j in run.metrics()["joints"]],
            "chatter": chatter(run.t, run.series["command"]).tolist()}


Config = str | dict[str, dict[str, Any]]  # a params file, or its sections


#: the realtime row uncompensated: the law as lockstep runs it (no delay, the differentiated y_ddot)
REALTIME_UNCOMPENSATED = {"timing.delay_source": "nominal", "timing.actuation_delay": 0.0,
                          "acceleration.realtime_source": "differentiated"}


def _realtime_cell(config: Config, kind: str, controller: dict[str, Any], duration: float, out: Path,
                   compensated: bool = True) -> dict[str, Any]:
    sections = read_params_file(config) if isinstance(config, str) else {k: dict(v) for k, v in config.items()}
    sections.setdefault("controller", {}).update(controller)
    folder = out / "realtime" / (kind + ("-compensated" if compensated else ""))
    with tempfile.NamedTemporaryFile("w", suffix=".yaml", delete=False) as f:
        f.write(params_file_text(sections))
        params = f.name
    try:
        # hydro-stack by module (the same interpreter): its console script need not be on PATH
        done = subprocess.run([sys.executable, "-m", "hydro_bringup.stack", "--config", params, "--controller", kind,
                               "--mode", "realtime", "--duration", str(duration), "--out", str(folder), "--quiet"],
                              capture_output=True, text=True, check=False)
    finally:
        os.unlink(params)
    if done.returncode != 0:
        return {"row": "realtime", "controller": kind, "error": done.stderr.strip().splitlines()[-1:]}
    metrics = json.loads((folder / "metrics.json").read_text())
    run = json.loads((folder / "run.json").read_text())
    return {"row": "realtime", "controller": kind, "rms": [j["rms_after_startup"] for j in metrics["joints"]],
            "arrival_p50_s": median_arrival(run)}


def median_arrival(run: dict[str, Any]) -> float:
    """The median time [s] from a sample to its command acting at the plant, from ``run.json``."""
    return float(run["diagnostics"]["plant"]["command_arrival_p50_us"]) * 1e-6


def realtime_figure(config: Config, out: Path, duration: float, controller: dict[str, Any], path: Path) -> Path:
    """C1's error per joint in the compensated realtime run under ``out`` against ``hydro-sim`` with
    the run's median latency as ``actuation.delay``; writes ``path`` and returns it."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder = out / "realtime" / "mrbfnn_rise-compensated"
    data = np.load(folder / "timeseries.npz")
    run = json.loads((folder / "run.json").read_text())
    latency = median_arrival(run)
    # lockstep compensates the delay it has as a nominal one
    sim = simulate(config, "mrbfnn_rise", duration, overrides={
        "plant": {"actuation.delay": latency}, "controller": {**controller, "timing.actuation_delay": latency}})
    valid = data["valid"].astype(bool)
    t_rt, e_rt = data["t"][valid], (data["position"] - data["reference"])[valid]
    e_sim = sim.series["position"] - sim.series["reference"]
    n = e_sim.shape[1]
    fig, axes = plt.subplots(n, 1, figsize=(9, 2.4 * n), sharex=True, squeeze=False)
    for j in range(n):
        ax = axes[j, 0]
        ax.plot(t_rt, 1e3 * e_rt[:, j], lw=0.8, label="realtime (hydro-stack, separate processes)")
        ax.plot(sim.t, 1e3 * e_sim[:, j], lw=0.8, label=f"lockstep / hydro-sim, delay {1e6 * latency:.0f} us")
        ax.axvspan(0.0, STARTUP_END_S, color="0.9", zorder=0)
        ax.set_ylabel(f"joint {j + 1} error [mrad]")
    axes[0, 0].legend(loc="upper right", fontsize=8)
    axes[-1, 0].set_xlabel("t [s]")
    fig.suptitle("C1 tracking error: realtime against lockstep with the median latency")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _format(cell: dict[str, Any] | None) -> str:
    if cell is None:
        return ""
    if "error" in cell:
        return "diverged" if "diverged" in str(cell["error"]) else "failed"
    return " / ".join(f"{1e3 * r:.3g}" for r in cell["rms"])


def table(results: list[dict[str, Any]], names: list[str], controllers: tuple[str, ...]) -> str:
    """The Markdown robustness table: rows ``names``, columns ``controllers``."""
    by = {(r["row"], r["controller"]): r for r in results}
    lines = ["| loop | " + " | ".join(LABELS[c] for c in controllers) + " |",
             "|---" * (len(controllers) + 1) + "|"]
    for name in names:
        lines.append(f"| {name} | " + " | ".join(_format(by.get((name, c))) for c in controllers) + " |")
    return "\n".join(lines) + "\n\n(RMS error after start-up, t >= 7 s, joint 1 / 2 / 3, mrad)"


@console
def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="hydro-robustness", description=__doc__.splitlines()[0])
    parser.add_argument("--config", required=True, help="ROS 2 params file (the paper scenario)")
    parser.add_argument("--duration", type=float, default=20.0, help="simulated seconds per run (default 20)")
    parser.add_argument("--out", required=True, type=Path, help="folder: table.md, all.json, realtime/")
    parser.add_argument("--controllers", nargs="+", choices=CONTROLLERS, default=list(CONTROLLERS))
    parser.add_argument("--jobs", type=int, default=2, help="runs in parallel (default 2)")
    parser.add_argument("--engine", choices=ENGINES, default="auto",
                        help="auto (default): the compiled engine for every row it covers, else the reference path")
    parser.add_argument("--uncompensated", action="store_true", help="also every row without the compensation")
    parser.add_argument("--no-realtime", action="store_true", help="skip the realtime row (needs ROS 2)")
    parser.add_argument("--rows", nargs="+", default=None, help="only these rows (names as in the table)")
    parser.add_argument("--figure", type=Path, default=None,
                        help="PNG of C1's error in realtime against lockstep at the median latency")
    parser.add_argument("--realtime-delay", type=float, default=None,
                        help="a nominal timing.actuation_delay for the realtime row [s], instead of the "
                        "controller's measured delays (its default in realtime)")
    add_override_argument(parser)
    args = parser.parse_args(argv)
    if not args.duration > STARTUP_END_S:
        parser.error(f"--duration must exceed the start-up, {STARTUP_END_S:g} s")
    try:
        sections = read_with_overrides(args.config, args.set)
        if args.set:  # a value the plant or the law refuses stops here, not as a table of failed cells
            simulate(sections, None, 0.0)
    except HydroError as exc:
        print(f"hydro-robustness: {exc}", file=sys.stderr)
        return 2
    config: Config = sections if args.set else args.config
    n = len(sections["/**"]["joint_names"])
    controllers = tuple(args.controllers)
    spec = rows(n)
    if args.rows is not None:
        unknown = sorted(set(args.rows) - set(spec))
        if unknown:
            parser.error(f"unknown rows {unknown}; the rows are {list(spec)}")
        spec = {k: v for k, v in spec.items() if k in args.rows}
    names: list[str] = []
    jobs = []
    realtime_controller: dict[str, Any] = {}
    for name, (plant, controller) in spec.items():
        if name == "realtime":
            continue
        variants = [(name, controller)]
        if args.uncompensated and controller:
            variants.append((f"{name}, uncompensated", {}))
        for label, ctrl in variants:
            names.append(label)
            jobs += [(config, label, kind, plant, ctrl, args.duration, args.engine) for kind in controllers]
    with ProcessPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        results = list(pool.map(_cell, jobs))
    if not args.no_realtime and "realtime" in spec:
        at = names.index("all together") if "all together" in names else len(names)
        delay = args.realtime_delay
        if args.uncompensated:
            names.insert(at, "realtime, uncompensated")
            for kind in controllers:
                results.append({**_realtime_cell(config, kind, REALTIME_UNCOMPENSATED, args.duration, args.out,
                                                 compensated=False), "row": "realtime, uncompensated"})
        if delay is None:
            label = "realtime (measured delay)"
        else:
            realtime_controller.update({"timing.delay_source": "nominal", "timing.actuation_delay": delay})
            label = f"realtime (nominal delay {1e6 * delay:.0f} us)"
        names.insert(at, label)
        for kind in controllers:
            cell = _realtime_cell(config, kind, realtime_controller, args.duration, args.out)
            cell["row"] = label
            results.append(cell)
    text = table(results, names, controllers)
    by = {(r["row"], r["controller"]): r for r in results}
    chat = ["| valve command > 50 Hz, RMS | " + " | ".join(LABELS[c] for c in controllers) + " |",
            "|---" * (len(controllers) + 1) + "|"]
    for name in [r for r in ("ideal", "sensors", "sensors, uncompensated", "all together") if r in names]:
        cells = [" / ".join(f"{v:.3g}" for v in by[(name, c)].get("chatter", [])) for c in controllers]
        chat.append(f"| {name} | " + " | ".join(cells) + " |")
    text += "\n\n" + "\n".join(chat) + "\n\n(fraction of full spool travel, t >= 7 s, joint 1 / 2 / 3)"
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "table.md").write_text(text + "\n")
    (args.out / "all.json").write_text(json.dumps(results, indent=2) + "\n")
    print(text)
    if args.figure is not None:
        try:
            print(f"wrote {realtime_figure(config, args.out, args.duration, realtime_controller, args.figure)}")
        except (OSError, KeyError) as exc:
            print(f"hydro-robustness: no realtime run to plot under {args.out}: {exc}", file=sys.stderr)
            return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
