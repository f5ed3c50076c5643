"""Build the compiled engine's kernels ahead of time (``make setup`` runs this once per checkout).

``python -m hydro_analysis.aot`` runs short ``hydro-sim`` compiled-engine runs in this process
(C1 and C2 on the paper scenario, C1 compensated, and PID) while :mod:`hydro_model.jit` records
the argument types of every kernel called from Python, then compiles exactly those calls with
numba's ``pycc`` into one C extension (:data:`hydro_model.jit.AOT_DIR`), from the same source the
JIT compiles. A later
process calls that build without importing numba; it checks that no kernel source changed since
(:func:`hydro_model.jit.kernel_digest` in the manifest) and otherwise falls back to numba's JIT
(:func:`hydro_model.jit.aot_status` says which).
A failed build (no C compiler, a numba without ``pycc``) leaves the JIT path, which needs neither.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import io
import json
import shutil
import sys
import tempfile
import time
import warnings
from pathlib import Path
from typing import Any

from hydro_model import jit

#: The runs whose Python-level kernel calls the build holds: what ``hydro-sim`` and ``hydro-campaign``
#: do on the paper scenario with either backstepping controller.
CONTROLLERS = ("mrbfnn_rise", "feedback_linearization")
#: A compensated run's overrides (its compiled loop takes other argument types than the plain law's).
COMPENSATED = {"plant": {"actuation.delay": 0.001, "valve.time_constant": [0.005] * 3},
               "controller": {"timing.actuation_delay": 0.001, "valve.time_constant": [0.005] * 3,
                              "valve_states.use": True}}


#: A run with noisy sensors and the state filter.
FILTERED = {"plant": {"actuation.delay": 0.001, "sensors.position_noise": [1e-5] * 3},
            "controller": {"timing.actuation_delay": 0.001, "state_filter.position_noise": [1e-5] * 3}}


def _paper_config() -> Path:
    for base in (Path.cwd(), *Path(__file__).resolve().parents):
        candidate = base / "config" / "wrist_3dof.yaml"
        if candidate.exists():
            return candidate
    raise FileNotFoundError("config/wrist_3dof.yaml")


def record(config: Path, tmp: Path) -> dict[str, dict[Any, Any]]:
    """Run the compiled engine briefly, writing its files, and return the recorded kernel calls."""
    jit.start_recording()
    from hydro_analysis import sim

    for controller in CONTROLLERS:
        with contextlib.redirect_stdout(io.StringIO()):
            code = sim.main(["--config", str(config), "--controller", controller, "--duration", "0.01", "--engine",
                             "compiled", "--quiet", "--out", str(tmp / controller)])
        if code != 0:
            raise RuntimeError(f"hydro-sim --controller {controller} failed ({code})")
    # the compensated laws' loop (hydro_controller.fast_compensation): the delay and valves compensated
    sim.simulate(config, "mrbfnn_rise", 0.01, overrides=COMPENSATED, engine="compiled")
    sim.simulate(config, "pid", 0.01, engine="compiled")  # PID's loop
    # the state filter's design, on the reference path's model, before a compiled noisy run
    sim.simulate(config, "mrbfnn_rise", 0.01, overrides=FILTERED, engine="compiled")
    _record_wall_clock_law(config)
    _record_realtime_plant(config)
    return jit.recorded()


def _record_realtime_plant(config: Path) -> None:
    """The realtime plant node's simulator: its warm-up runs every path of its compiled period (whole,
    and split at a command's arrival)."""
    from hydro_common.params_file import node_params, read_params_file
    from hydro_plant.simulated_arm import SimulatedArm

    SimulatedArm(node_params(read_params_file(config), "plant"), engine="compiled", eager=True,
                 rest_until_commanded=True)


def _record_wall_clock_law(config: Path) -> None:
    """A few updates of the controller node's law on the wall clock (its compiled update, called from
    Python), with and without the measured spool."""
    from hydro_analysis.sim import valve_state
    from hydro_common.params_file import node_params, read_params_file
    from hydro_controller.factory import make_controller
    from hydro_model.common import joint_count
    from hydro_model.trajectories import trajectory_from_params
    from hydro_plant.plant import HydraulicManipulatorPlant, measure

    sections = read_params_file(config)
    for valves in (False, True):
        values = {**node_params(sections, "controller"), "valve_states.use": valves}
        law = make_controller(values, wall_time=True)
        assert law.takes_sample_age  # timing.delay_source measured: compensated
        plant = HydraulicManipulatorPlant(node_params(sections, "plant"))
        trajectory = trajectory_from_params(node_params(sections, "trajectory"), joint_count(values))
        for k in range(3):
            law.set_sample_age(0.001)
            plant.step(law.update(k * 1e-3, measure(plant), trajectory.sample(k * 1e-3),
                                  valve_state(plant) if valves else None))


def build(out_dir: Path, config: Path, verbose: bool = False) -> int:
    """Record, compile and install the build into ``out_dir``; returns the number of exports."""
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        calls = record(config, tmp)
        jit.name_dispatchers()  # the build's kernels see their callees as numba does, and inline them
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # pycc's pending-deprecation notice
            pycc: Any = importlib.import_module("numba.pycc")
        cc = pycc.CC(jit.AOT_MODULE)
        cc.output_dir = str(tmp / "build")
        cc.verbose = verbose
        exports: list[dict[str, Any]] = []
        for name in sorted(calls):
            kernel = jit.kernel(name)
            for key, argtypes in calls[name].items():
                result = kernel.dispatcher.overloads.get(argtypes)
                if result is None:
                    continue  # numba compiled the call for converted types: leave it to the JIT
                export = f"k{len(exports)}"
                cc.export(export, result.signature)(kernel.py_func)
                exports.append({"kernel": name, "key": key, "export": export})
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            cc.compile()
        built = next((tmp / "build").glob(f"{jit.AOT_MODULE}*"))
        manifest = {"python": sys.implementation.cache_tag, "file": built.name, "kernels": jit.kernel_digest(),
                    "sources": jit.source_digest(jit.kernel_sources()), "exports": exports}
        out_dir.mkdir(parents=True, exist_ok=True)
        (out_dir / jit.AOT_MANIFEST.name).unlink(missing_ok=True)  # never a manifest naming a half-written module
        shutil.copy2(built, out_dir / (built.name + ".tmp"))
        (out_dir / (built.name + ".tmp")).replace(out_dir / built.name)
        tmp_manifest = out_dir / "hydro_aot.json.tmp"
        tmp_manifest.write_text(json.dumps(manifest, indent=1))
        tmp_manifest.replace(out_dir / jit.AOT_MANIFEST.name)
    return len(exports)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m hydro_analysis.aot", description=__doc__.splitlines()[0])
    parser.add_argument("--config", type=Path, default=None, help="params file of the recorded runs "
                        "(default: config/wrist_3dof.yaml)")
    parser.add_argument("--verbose", action="store_true", help="show the compiler's commands")
    args = parser.parse_args(argv)
    start = time.perf_counter()
    try:
        count = build(jit.AOT_DIR, args.config or _paper_config(), args.verbose)
    except Exception as exc:
        print(f"hydro_analysis.aot: no ahead-of-time build ({type(exc).__name__}: {exc}); the compiled engine "
              "uses numba's JIT", file=sys.stderr)
        return 0
    print(f"ahead-of-time build: {count} kernel calls in {time.perf_counter() - start:.0f} s -> {jit.AOT_DIR}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
