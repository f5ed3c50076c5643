"""hydro-report: a bag of a run gives hydro-sim's metrics for it, plus reversal and start-up errors, and
the paper's figures; any number of joints; clear errors for missing topics, broken bags, existing output."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from bag_helpers import write_run_bag
from conftest import PAPER_CONFIG
from hydro_analysis.metrics import tracking_metrics
from hydro_analysis.report import main
from hydro_analysis.runmetrics import reversal_errors, velocity_reversals
from hydro_analysis.sim import RunResult, simulate
from hydro_common.params_file import read_params_file
from hydro_model.examples import serial_chain_sections, serial_chain_urdf

DURATION = 8.0  # past the 7 s start-up, so every metric is defined


@pytest.fixture(scope="module")
def paper_runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[RunResult, Path]]:
    """C1 and C2 on the paper scenario, each written into a bag as the node stack publishes it."""
    root = tmp_path_factory.mktemp("bags")
    runs = {}
    for controller in ("mrbfnn_rise", "feedback_linearization"):
        result = simulate(PAPER_CONFIG, controller, DURATION)
        write_run_bag(result, root / controller, controller_type=controller)
        runs[controller] = (result, root / controller)
    return runs


@pytest.fixture(scope="module")
def short_run() -> RunResult:
    return simulate(PAPER_CONFIG, "pid", 0.5)


def base_metrics(entry: dict[str, Any], like: dict[str, Any]) -> dict[str, Any]:
    """The keys of hydro-sim's metrics.json out of a hydro-report entry."""
    out = {k: entry[k] for k in like}
    out["joints"] = [{k: j[k] for k in sj} for j, sj in zip(entry["joints"], like["joints"], strict=True)]
    return out


def assert_same(got: Any, want: Any, rel: float = 1e-12, where: str = "metrics") -> None:
    """Equal structure and strings; numbers equal to ``rel``, NaN where NaN is expected."""
    if isinstance(want, dict):
        assert isinstance(got, dict) and set(got) == set(want), where
        for key in want:
            assert_same(got[key], want[key], rel, f"{where}.{key}")
    elif isinstance(want, list):
        assert isinstance(got, list) and len(got) == len(want), where
        for i, (g, w) in enumerate(zip(got, want, strict=True)):
            assert_same(g, w, rel, f"{where}[{i}]")
    elif isinstance(want, float) and not isinstance(got, str):
        if np.isnan(want):
            assert isinstance(got, float) and np.isnan(got), f"{where}: {got} != {want}"
        else:
            assert got == pytest.approx(want, rel=rel, abs=1e-15), where
    else:
        assert got == want, f"{where}: {got!r} != {want!r}"


def read_entries(out: Path) -> list[dict[str, Any]]:
    return json.loads((out / "metrics.json").read_text())


def test_report_gives_the_metrics_of_hydro_sim_and_the_papers_figures(
        paper_runs: dict[str, tuple[RunResult, Path]], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "report"
    bags = [str(bag) for _, bag in paper_runs.values()]
    assert main([*bags, "--out", str(out), "--config", str(PAPER_CONFIG)]) == 0
    entries = read_entries(out)
    assert [e["controller"] for e in entries] == list(paper_runs)
    for entry, (result, bag) in zip(entries, paper_runs.values(), strict=True):
        sim = result.metrics()  # what hydro-sim writes into metrics.json for this run
        assert_same(base_metrics(entry, sim), sim)
        assert entry["samples"] == result.t.size and entry["bag"] == str(bag)
        assert entry["controller_source"] == "diagnostics" and entry["cut_short"] is None
        assert entry["unpaired_samples"] == 0 and entry["message_counts"]["/joint_states"] == result.t.size
        for j, joint in enumerate(entry["joints"]):
            err = result.series["position"][:, j] - result.series["reference"][:, j]
            startup = result.t < 7.0
            assert joint["max_abs_startup"] == pytest.approx(np.max(np.abs(err[startup])))
            # eq. (44) at 0.5 rad/s: x1d_dot changes sign near t = 4.5 s (and later every 2*pi/... s)
            assert joint["reversals"] and 4.0 < joint["reversals"][0]["t"] < 5.0
            assert joint["max_abs_at_reversal"] == pytest.approx(max(abs(r["error"]) for r in joint["reversals"]))
    figures = {p.name for p in out.glob("*.png")}
    assert figures == {"fig4_joint_angles.png", "fig5_tracking_error_joint1.png", "fig6_tracking_error_joint2.png",
                       "fig7_tracking_error_joint3.png", "valve_commands.png", "chamber_pressures.png",
                       "disturbance_estimates.png"}
    for name in figures:
        data = (out / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000, name
    md = (out / "metrics.md").read_text()
    assert "| mrbfnn_rise |" in md and "| feedback_linearization |" in md and "max at reversal" in md
    assert "![fig4_joint_angles](fig4_joint_angles.png)" in md
    assert "| mrbfnn_rise |" in capsys.readouterr().out


def test_sqlite3_bag_gives_the_same_metrics(short_run: RunResult, tmp_path: Path) -> None:
    write_run_bag(short_run, tmp_path / "db", storage="sqlite3", controller_type="pid")
    assert main([str(tmp_path / "db"), "--out", str(tmp_path / "out"), "--no-figures"]) == 0
    (entry,) = read_entries(tmp_path / "out")
    sim = short_run.metrics()  # NaN after start-up (a 0.5 s run), as hydro-sim writes it
    assert_same(base_metrics(entry, sim), sim)


def test_controller_name_falls_back_to_custom_data_then_the_bag_name(short_run: RunResult, tmp_path: Path) -> None:
    write_run_bag(short_run, tmp_path / "tagged", custom_data={"controller_type": "pid"})
    write_run_bag(short_run, tmp_path / "anonymous_run")
    assert main([str(tmp_path / "tagged"), str(tmp_path / "anonymous_run"), "--out", str(tmp_path / "out"),
                 "--no-figures"]) == 0
    tagged, anonymous = read_entries(tmp_path / "out")
    assert (tagged["controller"], tagged["controller_source"]) == ("pid", "custom_data")
    assert (anonymous["controller"], anonymous["controller_source"]) == ("anonymous_run", "bag name")


def test_any_number_of_joints(short_run: RunResult, tmp_path: Path) -> None:
    urdf = tmp_path / "chain2.urdf"
    urdf.write_text(serial_chain_urdf(2))
    sections = serial_chain_sections(2, urdf, read_params_file(PAPER_CONFIG))
    config = tmp_path / "chain2.yaml"
    config.write_text(yaml.safe_dump({node: {"ros__parameters": values} for node, values in sections.items()}))
    chain = simulate(config, "mrbfnn_rise", 0.5)
    write_run_bag(chain, tmp_path / "chain2", controller_type="mrbfnn_rise")
    write_run_bag(short_run, tmp_path / "wrist", controller_type="pid")
    out = tmp_path / "out"
    assert main([str(tmp_path / "chain2"), str(tmp_path / "wrist"), "--out", str(out), "--config", str(config)]) == 0
    two, three = read_entries(out)
    assert [j["name"] for j in two["joints"]] == ["joint1", "joint2"] and len(three["joints"]) == 3
    sim = chain.metrics()
    assert base_metrics(two, sim)["joints"][0]["rms"] == pytest.approx(sim["joints"][0]["rms"], rel=1e-12)
    # runs with different joints are drawn apart, one error figure per joint
    assert {p.name for p in (out / "joints1_2dof").glob("fig*.png")} == {
        "fig4_joint_angles.png", "fig5_tracking_error_joint1.png", "fig6_tracking_error_joint2.png"}
    assert (out / "joints1_2dof" / "disturbance_estimates.png").exists()
    assert (out / "joints2_3dof" / "fig7_tracking_error_joint3.png").exists()


def test_truncated_bag_is_reported_up_to_where_it_was_cut(paper_runs: dict[str, tuple[RunResult, Path]],
                                                          tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    result, bag = paper_runs["mrbfnn_rise"]
    cut = tmp_path / "cut"
    shutil.copytree(bag, cut)
    mcap = cut / "mrbfnn_rise_0.mcap"
    os.truncate(mcap, mcap.stat().st_size // 2)
    assert main([str(cut), "--out", str(tmp_path / "out"), "--no-figures"]) == 0
    assert "warning" in capsys.readouterr().err.lower()
    (entry,) = read_entries(tmp_path / "out")
    assert "cut short" in entry["cut_short"]
    n = entry["samples"]
    assert 0 < n < result.t.size
    # exactly the metrics of the run's first n samples
    expected = tracking_metrics("mrbfnn_rise", result.t[:n], result.series["position"][:n],
                                result.series["reference"][:n], result.joint_names)
    assert_same(base_metrics(entry, expected), expected)


def test_missing_topics_are_named(short_run: RunResult, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    write_run_bag(short_run, tmp_path / "noref", skip_topics=("/reference", "/controller/signals"))
    assert main([str(tmp_path / "noref"), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "missing topic(s) reference" in err and "/joint_states" in err and "Traceback" not in err
    assert not (tmp_path / "out").exists()


def test_broken_bags_are_refused_with_a_message(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    garbage = tmp_path / "garbage"
    garbage.mkdir()
    (garbage / "metadata.yaml").write_text("not: [a bag\n")
    assert main([str(garbage), "--out", str(tmp_path / "out")]) == 2
    assert "metadata.yaml" in capsys.readouterr().err
    (tmp_path / "noise.mcap").write_bytes(os.urandom(10_000))
    assert main([str(tmp_path / "noise.mcap"), "--out", str(tmp_path / "out")]) == 2
    assert "not an MCAP file" in capsys.readouterr().err
    assert main([str(tmp_path / "absent"), "--out", str(tmp_path / "out")]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_existing_output_is_not_overwritten_without_force(short_run: RunResult, tmp_path: Path,
                                                          capsys: pytest.CaptureFixture[str]) -> None:
    write_run_bag(short_run, tmp_path / "bag", controller_type="pid")
    out = tmp_path / "out"
    out.mkdir()
    (out / "metrics.json").write_text("earlier results\n")
    assert main([str(tmp_path / "bag"), "--out", str(out), "--no-figures"]) == 2
    assert "--force" in capsys.readouterr().err
    assert (out / "metrics.json").read_text() == "earlier results\n"
    assert main([str(tmp_path / "bag"), "--out", str(out), "--no-figures", "--force"]) == 0
    assert read_entries(out)[0]["controller"] == "pid"


def test_velocity_reversals_and_the_errors_there() -> None:
    t = np.arange(0.0, 20.0, 0.001)
    velocity = np.cos(0.5 * t) * (1.0 - np.exp(-0.01 * t**3))  # starts at rest: no reversal at t = 0
    times = velocity_reversals(t, velocity)
    assert times == pytest.approx([np.pi, 3 * np.pi, 5 * np.pi], abs=1e-6)
    error = np.where(t > 3 * np.pi, 1e-3, 0.0) + 1e-4 * t
    rows = reversal_errors(t, error, times, window=0.5)
    assert rows[0]["error"] == pytest.approx(1e-4 * np.pi, rel=1e-6)
    assert rows[1]["peak_abs"] == pytest.approx(1e-3 + 1e-4 * (3 * np.pi + 0.5), rel=1e-3)
    assert velocity_reversals(t, np.zeros_like(t)) == []


@pytest.mark.parametrize("stamped", [True, False])
def test_valve_commands_read_from_either_layout(short_run: RunResult, tmp_path: Path, stamped: bool) -> None:
    """A bag's valve commands, stamped JointState (each at the sample it answers) or the earlier
    Float64MultiArray (at its bag time, moved onto the stamp time line), give the run's commands."""
    from hydro_analysis.bagseries import load_run

    write_run_bag(short_run, tmp_path / "bag", controller_type="pid", stamped_commands=stamped)
    run = load_run(tmp_path / "bag")
    assert run.command is not None
    assert np.array_equal(run.command.values, short_run.series["command"])
    assert np.allclose(run.command.t, short_run.t, rtol=0.0, atol=1e-9)



@pytest.mark.parametrize("points", [1, 10, 50])
def test_reference_read_from_one_or_many_points_a_message(short_run: RunResult, tmp_path: Path, points: int) -> None:
    """A bag's reference, one point a message (older bags, other publishers: time_from_start 0) or the
    trajectory node's several (each at header.stamp + time_from_start), gives the run's reference."""
    from hydro_analysis.bagseries import load_run

    written = write_run_bag(short_run, tmp_path / "bag", controller_type="pid", reference_points=points)
    assert len(written["/reference"]) == -(-short_run.t.size // points)
    run = load_run(tmp_path / "bag")
    assert run.unpaired == 0 and run.unused_references == 0 and run.notes == []
    np.testing.assert_allclose(run.t, short_run.t, rtol=0.0, atol=1e-12)
    for key in ("reference", "reference_velocity", "reference_acceleration"):
        assert np.array_equal(getattr(run, key), short_run.series[key]), key


def test_a_reference_message_with_time_from_start_going_back_is_skipped_whole(short_run: RunResult,
                                                                               tmp_path: Path) -> None:
    from bag_helpers import contract_messages
    from hydro_analysis.bagseries import load_run
    from hydro_bag.recorder import BagRecorder, default_typestore

    store = default_typestore()
    with BagRecorder(tmp_path / "bag", storage="mcap", flush_interval=None) as rec:
        for ns, topic, msgtype, msg in contract_messages(short_run, 1_000_000, "pid", reference_points=5):
            if topic == "/reference" and ns == 10_000_000:  # points 10-14: the fourth one's time_from_start back
                msg.points[3].time_from_start.nanosec = 1_000_000
            if not rec.has_topic(topic):
                rec.add_topic(topic, msgtype)
            rec.write(topic, ns, store.serialize_cdr(msg, msgtype))
    run = load_run(tmp_path / "bag")
    assert run.unpaired == 5
    assert run.notes == ["reference messages skipped, their time_from_start negative or not increasing: 1"]
    assert 0.010 not in np.round(run.t, 6).tolist() and 0.015 in np.round(run.t, 6).tolist()
