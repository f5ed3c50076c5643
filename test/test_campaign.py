"""hydro-campaign: spec validation, determinism across executors (serial, local cluster, a scheduler
with worker processes), resume, a worker killed mid-campaign, and the worst-case rerun command."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from hydro_analysis import campaign
from hydro_analysis.campaign import main, read_runs_csv

REPO = Path(__file__).resolve().parents[1]
CONFIG = REPO / "config" / "wrist_3dof.yaml"

#: 10 draws x 2 controllers = 20 runs; 4 s each: long enough that a worker can be killed while runs are
#: outstanding (the compiled engine runs one in about 0.1 s of CPU), short on a loaded machine.
SPEC = """\
controllers: [mrbfnn_rise, feedback_linearization]
duration: {duration}
samples: 10
seed: 7
parameters:
  plant.payload.mass: {{uniform: [5.0, 20.0]}}
  plant.hydraulics.bulk_modulus: {{normal: [600.0e+6, 30.0e+6]}}
  plant.friction.coulomb: {{log_uniform: [10.0, 200.0], joints: [1, 2]}}
  plant.friction.viscous: {{values: [100.0, 200.0]}}
"""


def _spec(tmp_path: Path, duration: float = 4.0, text: str | None = None) -> Path:
    path = tmp_path / "spec.yaml"
    path.write_text(text if text is not None else SPEC.format(duration=duration))
    return path


def _table(out: Path) -> list[dict[str, str]]:
    """runs.csv without the wall time (the one column that may differ)."""
    rows = read_runs_csv(out / "runs.csv")
    for r in rows:
        del r["wall_s"]
    return rows


@pytest.fixture(scope="module")
def serial(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[dict[str, str]]]:
    """The 20-run campaign done serially in this process (the reference of the executor tests)."""
    tmp = tmp_path_factory.mktemp("serial")
    out = tmp / "out"
    assert main(["--config", str(CONFIG), "--spec", str(_spec(tmp)), "--out", str(out), "--workers", "0",
                 "--quiet"]) == 0
    return out, _table(out)


def test_serial_table_has_every_run_and_column(serial) -> None:
    out, rows = serial
    assert len(rows) == 20
    assert [r["controller"] for r in rows[:2]] == ["mrbfnn_rise", "feedback_linearization"]
    assert all(r["status"] == "ok" for r in rows)
    header = list(rows[0])
    for col in ("draw", "plant.payload.mass", "plant.hydraulics.bulk_modulus", "plant.friction.coulomb.joint1",
                "plant.friction.coulomb.joint2", "plant.friction.viscous.joint3", "rms_after_startup.joint1",
                "max_abs.joint3"):
        assert col in header
    assert "plant.friction.coulomb.joint3" not in header  # joints: [1, 2]
    # both controllers of a draw see the same plant; draws differ
    assert rows[0]["plant.payload.mass"] == rows[1]["plant.payload.mass"]
    assert len({r["plant.payload.mass"] for r in rows}) == 10
    assert all(5.0 <= float(r["plant.payload.mass"]) <= 20.0 for r in rows)
    assert {r["plant.friction.viscous.joint1"] for r in rows} == {"100.0", "200.0"}
    assert all(float(r["max_abs.joint1"]) > 0.0 for r in rows)
    report = (out / "report.md").read_text()
    assert "C1/C2" in report and "## Worst cases" in report
    for png in ("rms_by_joint.png", "ratio_by_joint.png", "ratio_vs_parameters.png"):
        assert (out / png).stat().st_size > 1000


def test_worst_case_command_reruns_it_alone(serial, tmp_path) -> None:
    out, rows = serial
    report = (out / "report.md").read_text()
    line = next(x.strip().strip("`") for x in report.splitlines() if x.strip().startswith("`hydro-sim"))
    args = line.split()[1:]
    args[args.index("--out") + 1] = str(tmp_path / "rerun")
    from hydro_analysis.sim import main as sim_main

    assert sim_main(args) == 0
    metrics = json.loads((tmp_path / "rerun" / "metrics.json").read_text())
    draw = int(Path(args[args.index("--config") + 1]).stem.split("-")[1])
    controller = args[args.index("--controller") + 1]
    row = next(r for r in rows if int(r["draw"]) == draw and r["controller"] == controller)
    for j in metrics["joints"]:
        assert repr(j["max_abs"]) == row[f"max_abs.{j['name']}"]


def test_local_cluster_of_two_workers_equals_serial(serial, tmp_path) -> None:
    out = tmp_path / "out"
    assert main(["--config", str(CONFIG), "--spec", str(_spec(tmp_path)), "--out", str(out), "--workers", "2",
                 "--quiet"]) == 0
    assert _table(out) == serial[1]


def test_resume_runs_only_what_is_missing(serial, tmp_path, monkeypatch) -> None:
    out = tmp_path / "out"
    spec = _spec(tmp_path)
    assert main(["--config", str(CONFIG), "--spec", str(spec), "--out", str(out), "--workers", "0", "--quiet"]) == 0
    for rid in ("00003-mrbfnn_rise", "00007-feedback_linearization"):
        (out / "runs" / f"{rid}.json").unlink()
    ran: list[str] = []
    real = campaign.run_one

    def counting(sections, controller, duration, overrides):
        ran.append(controller)
        return real(sections, controller, duration, overrides)

    monkeypatch.setattr(campaign, "run_one", counting)
    assert main(["--config", str(CONFIG), "--spec", str(spec), "--out", str(out), "--workers", "0", "--quiet"]) == 0
    assert sorted(ran) == ["feedback_linearization", "mrbfnn_rise"]
    assert _table(out) == serial[1]


def test_out_of_another_campaign_is_refused(serial, tmp_path, capsys) -> None:
    out, _ = serial
    other = _spec(tmp_path, duration=2.0)
    assert main(["--config", str(CONFIG), "--spec", str(other), "--out", str(out), "--workers", "0"]) == 1
    assert "another spec" in capsys.readouterr().err


def _start(args: list[str], log: Path) -> subprocess.Popen:
    env = dict(os.environ, DASK_DISTRIBUTED__WORKER__DAEMON="False")
    return subprocess.Popen([sys.executable, "-m", *args], stdout=log.open("w"), stderr=subprocess.STDOUT,
                            start_new_session=True, env=env, cwd=log.parent)


def _wait_for(predicate, timeout: float, what: str, poll: float = 0.1) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(poll)


def test_scheduler_and_two_worker_processes_give_the_same_table_when_one_worker_is_killed(serial, tmp_path):
    """A scheduler and two workers (no nanny, so a killed worker stays dead) that this test starts;
    one worker is killed while runs are outstanding; Dask reruns its tasks on the other."""
    sched_file = tmp_path / "scheduler.json"
    procs: list[subprocess.Popen] = []
    try:
        procs.append(_start(["distributed.cli.dask_scheduler", "--host", "127.0.0.1", "--port", "0",
                             "--no-dashboard", "--scheduler-file", str(sched_file)], tmp_path / "scheduler.log"))
        _wait_for(sched_file.exists, 60, "the scheduler file")
        address = json.loads(sched_file.read_text())["address"]
        for i in range(2):
            procs.append(_start(["distributed.cli.dask_worker", address, "--nthreads", "1", "--no-nanny",
                                 "--no-dashboard", "--name", f"w{i}"], tmp_path / f"worker{i}.log"))
        out = tmp_path / "out"
        client = subprocess.Popen([sys.executable, "-m", "hydro_analysis.campaign", "--config", str(CONFIG),
                                   "--spec", str(_spec(tmp_path)), "--out", str(out),
                                   "--scheduler", address, "--quiet"],
                                  stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        procs.append(client)
        runs = out / "runs"
        # the compiled engine runs one of these in tens of milliseconds: kill soon after the first two
        _wait_for(lambda: (runs.exists() and len(list(runs.glob("*.json"))) >= 2) or client.poll() is not None,
                  240, "two finished runs", poll=0.01)
        done_at_kill = len(list(runs.glob("*.json")))
        assert done_at_kill < 20, "the campaign finished before the worker could be killed"
        os.killpg(procs[1].pid, signal.SIGKILL)
        _, stderr = client.communicate(timeout=300)
        assert client.returncode == 0, stderr
        assert procs[1].wait(timeout=10) == -signal.SIGKILL
        assert _table(out) == serial[1]
    finally:
        for p in procs:
            if p.poll() is None:
                if p is procs[-1] and p.args[0] == sys.executable and "hydro_analysis.campaign" in p.args:
                    p.kill()
                else:
                    os.killpg(p.pid, signal.SIGTERM)
                try:
                    p.wait(timeout=20)
                except subprocess.TimeoutExpired:
                    os.killpg(p.pid, signal.SIGKILL)
                    p.wait(timeout=10)


BAD_SPECS = [
    ("plant.payload.mass: {uniform: [5.0, 20.0]}", "plant.payload.masss: {uniform: [5.0, 20.0]}",
     "parameters.plant.payload.masss"),
    ("plant.payload.mass: {uniform: [5.0, 20.0]}", "plant.payload.mass: {gaussian: [5.0, 20.0]}",
     "parameters.plant.payload.mass.gaussian"),
    ("plant.payload.mass: {uniform: [5.0, 20.0]}", "plant.payload.mass: {uniform: [-5.0, 20.0]}",
     "parameters.plant.payload.mass.uniform[0]"),
    ("plant.payload.mass: {uniform: [5.0, 20.0]}", "plant.payload.mass: {uniform: [20.0, 5.0]}",
     "parameters.plant.payload.mass.uniform"),
    ("plant.friction.viscous: {values: [100.0, 200.0]}", "plant.friction.viscous: {values: [100.0, -1.0]}",
     "parameters.plant.friction.viscous.values[1]"),
    ("plant.hydraulics.bulk_modulus: {normal: [600.0e+6, 30.0e+6]}",
     "plant.hydraulics.bulk_modulus: {normal: [100.0e+6, 300.0e+6]}", "parameters.plant.hydraulics.bulk_modulus"),
    ("joints: [1, 2]", "joints: [1, 4]", "parameters.plant.friction.coulomb.joints"),
    ("plant.payload.mass: {uniform: [5.0, 20.0]}", "pump.payload.mass: {uniform: [5.0, 20.0]}",
     "parameters.pump.payload.mass"),
    ("seed: 7", "seed: 7\nsample: 3", "sample"),
    ("samples: 10", "samples: 0", "samples"),
    ("[mrbfnn_rise, feedback_linearization]", "[mrbfnn_rise, lqr]", "controllers[1]"),
    ("plant.friction.viscous: {values: [100.0, 200.0]}",
     "plant.friction.viscous: {values: [100.0, 200.0], of: plant.payload.mas}", "parameters.plant.friction.viscous.of"),
    ("plant.hydraulics.bulk_modulus: {normal: [600.0e+6, 30.0e+6]}",
     "plant.hydraulics.bulk_modulus: {values: [1.0], of: plant.friction.viscous}",
     "parameters.plant.hydraulics.bulk_modulus.of"),
    ("plant.hydraulics.bulk_modulus: {normal: [600.0e+6, 30.0e+6]}",
     "plant.hydraulics.bulk_modulus: {values: [-1.0], of: plant.payload.mass}",
     "parameters.plant.hydraulics.bulk_modulus"),
    ("plant.friction.viscous: {values: [100.0, 200.0]}",
     "plant.friction.viscous: {values: [1.0], of: plant.friction.coulomb}", "parameters.plant.friction.viscous.of"),
    ("seed: 7", "seed: 7\nset:\n  plant.payload.mass: -1.0", "set.plant.payload.mass"),
    ("seed: 7", "seed: 7\nset:\n  plant.payload.mas: 1.0", "set.plant.payload.mas"),
]


@pytest.mark.parametrize("old,new,key", BAD_SPECS)
def test_malformed_spec_is_one_line_naming_the_key_exit_2(tmp_path, old, new, key) -> None:
    text = SPEC.format(duration=1.0)
    assert old in text
    spec = _spec(tmp_path, text=text.replace(old, new))
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "hydro_analysis.campaign", "--config", str(CONFIG), "--spec",
                           str(spec), "--out", str(out), "--workers", "0"], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith(f"hydro-campaign: {key}: "), lines[0]
    assert not out.exists()  # nothing ran, nothing written


def test_grid_is_the_product_of_values(tmp_path) -> None:
    from hydro_analysis.campaign_spec import load_spec
    from hydro_common.params_file import read_params_file

    text = ("controllers: [pid]\nduration: 1.0\ngrid: true\nparameters:\n"
            "  plant.payload.mass: {values: [0.0, 10.0]}\n"
            "  plant.friction.coulomb: {values: [10.0, 20.0, 30.0], joints: [3]}\n")
    spec, _ = load_spec(_spec(tmp_path, text=text), read_params_file(CONFIG))
    draws = spec.draws()
    assert len(draws) == 6 and spec.samples == 6
    assert {(d["plant.payload.mass"], d["plant.friction.coulomb.joint3"]) for d in draws} == {
        (m, c) for m in (0.0, 10.0) for c in (10.0, 20.0, 30.0)}
    over = spec.overrides(draws[0], read_params_file(CONFIG))
    assert over["plant"]["friction.coulomb"] == [50.0, 40.0, 10.0]  # joints 1, 2 keep the file's values


def test_set_values_and_factors_of_other_parameters_reach_every_draw(tmp_path) -> None:
    """``set:`` gives every draw its values; ``of:`` multiplies the named parameter's value in the same
    draw, entry by entry and through a chain, while runs.csv keeps the drawn factor."""
    from hydro_analysis.campaign_spec import load_spec
    from hydro_common.params_file import read_params_file

    sections = read_params_file(CONFIG)
    text = ("controllers: [mrbfnn_rise]\nduration: 1.0\nsamples: 5\nseed: 3\n"
            "set:\n  controller.valve_states.use: true\n  plant.sensors.seed: 11\nparameters:\n"
            "  plant.valve.time_constant: {uniform: [0.001, 0.01], joints: [2, 3]}\n"
            "  controller.valve.time_constant: {uniform: [0.7, 1.3], of: plant.valve.time_constant, joints: [2, 3]}\n"
            "  plant.actuation.delay: {values: [0.0005, 0.001]}\n"
            "  controller.timing.actuation_delay: {values: [2.0], of: plant.actuation.delay}\n"
            "  controller.state_filter.velocity_noise: {values: [0.5], of: controller.timing.actuation_delay}\n")
    spec, _ = load_spec(_spec(tmp_path, text=text), sections)
    for draw in spec.draws():
        over = spec.overrides(draw, sections)
        assert over["controller"]["valve_states.use"] is True and over["plant"]["sensors.seed"] == 11
        plant_tau, ctrl_tau = over["plant"]["valve.time_constant"], over["controller"]["valve.time_constant"]
        for j, name in ((1, "joint2"), (2, "joint3")):
            factor = draw[f"controller.valve.time_constant.{name}"]
            assert 0.7 <= factor <= 1.3 and ctrl_tau[j] == factor * plant_tau[j]
        assert plant_tau[0] == 0.0 and ctrl_tau[0] == 0.0  # joint 1 keeps the file's value
        assert draw["controller.timing.actuation_delay"] == 2.0
        assert over["controller"]["timing.actuation_delay"] == 2.0 * over["plant"]["actuation.delay"]
        assert over["controller"]["state_filter.velocity_noise"] == [over["plant"]["actuation.delay"]] * 3
    assert "controller.valve_states.use" not in spec.columns()


def test_the_report_ranks_the_parameters_by_what_they_explain(tmp_path) -> None:
    """A synthetic campaign whose first controller's error follows one parameter and whose ratio follows
    another: the ranking puts each first, and the report shows the section and its figure."""
    from hydro_analysis.campaign_report import sensitivity, write_report
    from hydro_analysis.campaign_spec import load_spec
    from hydro_common.params_file import read_params_file

    spec_text = """\
controllers: [mrbfnn_rise, feedback_linearization]
duration: 8.0
samples: 40
seed: 3
parameters:
  plant.payload.mass: {uniform: [0.0, 25.0]}
  plant.hydraulics.bulk_modulus: {uniform: [400.0e+6, 800.0e+6]}
  plant.friction.viscous: {values: [100.0, 200.0]}
"""
    spec_path = _spec(tmp_path, text=spec_text)
    sections = read_params_file(CONFIG)
    spec, _ = load_spec(spec_path, sections)
    draws = spec.draws()
    rng = np.random.default_rng(0)
    rows = []
    for d, drawn in enumerate(draws):
        mass, beta = drawn["plant.payload.mass"], drawn["plant.hydraulics.bulk_modulus"]
        c1 = 1e-5 * (1.0 + mass) * (1.0 + 0.01 * rng.random())  # the error grows with the payload
        c2 = c1 * (beta / 4e8) ** 3  # the ratio c1 / c2 falls with the bulk modulus
        for controller, rms in (("mrbfnn_rise", c1), ("feedback_linearization", c2)):
            rows.append({"draw": d, "controller": controller, "status": "ok", **drawn,
                         **{f"{k}.{j}": rms for k in ("rms_after_startup", "rms", "max_abs")
                            for j in spec.joint_names}})
    rho = sensitivity(spec, rows)
    joint = spec.joint_names[0]
    assert rho["plant.payload.mass"][f"error.{joint}"] > 0.95
    assert abs(rho["plant.hydraulics.bulk_modulus"][f"error.{joint}"]) < 0.5
    assert rho["plant.hydraulics.bulk_modulus"][f"ratio.{joint}"] < -0.95
    (tmp_path / "out").mkdir()
    report = write_report(tmp_path / "out", spec, rows, draws, sections, CONFIG, spec_path).read_text()
    section = report.split("## Which parameter matters", 1)[1]
    ranking = [line.split("|")[1].strip() for line in section.splitlines() if line.startswith("| plant.")]
    assert ranking[0] == "plant.payload.mass", ranking
    assert (tmp_path / "out" / "sensitivity.png").stat().st_size > 0 and "sensitivity.png" in section
