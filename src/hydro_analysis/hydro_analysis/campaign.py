"""``hydro-campaign``: many in-process runs over parameter spreads, on Dask, with a report.

``hydro-campaign --config F --spec S --out DIR [--scheduler ADDRESS] [--workers N]``

The spec (:mod:`hydro_analysis.campaign_spec`) says which parameters to spread and how; every draw
is run once per controller with the same parameters, so the controllers meet identical plants. Runs
go to a Dask cluster: a local one of ``--workers`` processes (default: one per core), an existing
scheduler with ``--scheduler``, or none with ``--workers 0`` (serial, in this process).

Each finished run is saved at once as ``DIR/runs/<draw>-<controller>.json``; running the same
command again skips those (resume), so an interrupted campaign or a worker that died loses nothing.
At the end ``DIR/runs.csv`` (one row per run), ``DIR/report.md`` and its PNG figures are written,
and ``DIR/worst/`` holds a params file per worst case with the ``hydro-sim`` command that reruns it.
Runs use the compiled engine where it supports them (``hydro-sim --engine auto``, so a worst case's
rerun command gives its metrics to the bit). A run that diverges or whose parameters the plant rejects
is a result too: its ``status`` says why
and its metrics are NaN. The metrics depend only on the seed, never on the workers or scheduler.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import sys
import time
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from hydro_analysis.campaign_spec import CampaignSpec, load_spec
from hydro_analysis.sim import simulate
from hydro_common.cli import console
from hydro_common.errors import ConfigError, HydroError
from hydro_common.params_file import read_params_file

STATUS_OK = "ok"


class CampaignError(HydroError):
    """The campaign cannot run as asked (output folder of another campaign, no scheduler, lost runs)."""


def run_id(draw: int, controller: str) -> str:
    """The name of one run: ``00012-mrbfnn_rise``."""
    return f"{draw:05d}-{controller}"


def run_one(sections: dict[str, dict[str, Any]], controller: str, duration: float,
            overrides: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """One run (executed on a worker): per-joint ``rms_after_startup`` and ``max_abs`` [rad], ``wall_s``.

    A run the model rejects or that diverges returns NaN metrics and the reason in ``status``.
    """
    wall = time.perf_counter()
    try:
        metrics = simulate(sections, controller, duration, overrides=overrides, engine="auto").metrics()
    except HydroError as exc:
        return {"status": str(exc), "rms_after_startup": None, "max_abs": None,
                "wall_s": time.perf_counter() - wall}
    return {"status": STATUS_OK, "rms_after_startup": [j["rms_after_startup"] for j in metrics["joints"]],
            "max_abs": [j["max_abs"] for j in metrics["joints"]], "wall_s": time.perf_counter() - wall}


# -- results on disk -------------------------------------------------------------------------
class ResultStore:
    """``DIR/campaign.json`` (what the campaign is) and one JSON per finished run in ``DIR/runs``."""

    def __init__(self, out: Path, identity: dict[str, Any]) -> None:
        self.out = out
        self.runs = out / "runs"
        meta = out / "campaign.json"
        if meta.exists():
            try:
                old = json.loads(meta.read_text())
            except (OSError, ValueError) as exc:
                raise CampaignError(f"{meta}: unreadable ({exc}); use another --out") from None
            if old != identity:
                raise CampaignError(f"{out} holds a campaign of another spec or params file; use another --out "
                                    "(or delete it)")
        elif out.exists() and any(out.iterdir()):
            raise CampaignError(f"{out} exists and is not a campaign folder; use another --out")
        self.runs.mkdir(parents=True, exist_ok=True)
        if not meta.exists():
            _atomic_write(meta, json.dumps(identity, indent=2) + "\n")

    def done(self) -> dict[str, dict[str, Any]]:
        """Finished runs by :func:`run_id` (a half-written file is ignored and will be rerun)."""
        out: dict[str, dict[str, Any]] = {}
        for f in sorted(self.runs.glob("*.json")):
            try:
                out[f.stem] = json.loads(f.read_text())
            except ValueError:
                continue
        return out

    def save(self, rid: str, result: dict[str, Any]) -> None:
        """Store one run's result (written to a temporary name, then renamed: never half a file)."""
        _atomic_write(self.runs / f"{rid}.json", json.dumps(result) + "\n")


def _atomic_write(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


# -- execution -------------------------------------------------------------------------------
class Progress:
    """A progress bar on stderr (redrawn in place on a terminal, a line per 10 % otherwise)."""

    def __init__(self, total: int, done: int) -> None:
        self.total = max(total, 1)
        self.done = done
        self.failed = 0
        self.start = time.perf_counter()
        self.first = done
        self.tty = sys.stderr.isatty()
        self._next = 0.0
        self.show()

    def tick(self, ok: bool) -> None:
        self.done += 1
        self.failed += 0 if ok else 1
        self.show()

    def show(self) -> None:
        frac = self.done / self.total
        if not self.tty and frac < self._next and self.done < self.total:
            return
        self._next = math.floor(frac * 10 + 1) / 10
        width = 30
        bar = "#" * int(width * frac) + "." * (width - int(width * frac))
        wall = time.perf_counter() - self.start
        ran = self.done - self.first
        eta = f"{wall / ran * (self.total - self.done):.0f} s left" if ran else ""
        failed = f"  {self.failed} not ok" if self.failed else ""
        line = f"campaign [{bar}] {self.done}/{self.total} runs{failed}  {eta}"
        print(("\r" if self.tty else "") + line, end="" if self.tty else "\n", file=sys.stderr, flush=True)
        if self.tty and self.done >= self.total:
            print(file=sys.stderr)


Task = tuple[str, str, dict[str, dict[str, Any]]]  # run id, controller, overrides


def _run_serial(tasks: list[Task], sections: dict[str, dict[str, Any]], duration: float,
                on_result: Callable[[str, dict[str, Any]], None]) -> list[str]:
    for rid, controller, overrides in tasks:
        on_result(rid, run_one(sections, controller, duration, overrides))
    return []


def _run_dask(tasks: list[Task], sections: dict[str, dict[str, Any]], duration: float,
              on_result: Callable[[str, dict[str, Any]], None], scheduler: str | None, workers: int
              ) -> list[str]:
    """Run ``tasks`` on Dask; returns the ids of runs lost (every retry's worker died)."""
    import dask
    from distributed import Client, LocalCluster, as_completed

    cluster = None
    with dask.config.set({"distributed.scheduler.allowed-failures": 5, "distributed.worker.daemon": False}):
        try:
            if scheduler:
                try:
                    client = Client(scheduler, timeout="20s")  # type: ignore[no-untyped-call]
                except (OSError, TimeoutError) as exc:
                    raise CampaignError(f"cannot reach the Dask scheduler at {scheduler}: {exc}") from None
            else:
                cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,  # type: ignore[no-untyped-call]
                                       dashboard_address=None, silence_logs=40)
                client = Client(cluster)  # type: ignore[no-untyped-call]
            lost: list[str] = []
            try:
                shared = client.scatter(sections, broadcast=True)  # type: ignore[no-untyped-call]
                futures = {client.submit(run_one, shared, controller, duration, overrides, key=f"hydro-run-{rid}",
                                         pure=False): rid for rid, controller, overrides in tasks}
                for future in as_completed(futures):  # type: ignore[no-untyped-call]
                    rid = futures[future]
                    try:
                        result = future.result()
                    except Exception as exc:  # a worker death (KilledWorker) or a lost connection
                        print(f"\nhydro-campaign: run {rid} lost: {type(exc).__name__}: {exc}", file=sys.stderr)
                        lost.append(rid)
                        continue
                    on_result(rid, result)
            finally:
                client.close()  # type: ignore[no-untyped-call]
        finally:
            if cluster is not None:
                cluster.close()
    return lost


def run_campaign(config: Path, spec_path: Path, out: Path, scheduler: str | None = None,
                 workers: int | None = None, progress: bool = True) -> dict[str, dict[str, Any]]:
    """Run every missing run of the campaign and write ``runs.csv``, the report and the worst cases.

    ``workers`` 0 runs serially in this process. Returns every run's result by :func:`run_id`.
    Raises :class:`ConfigError` for a bad spec or params file, :class:`CampaignError` for a folder of
    another campaign, an unreachable scheduler or runs lost to dead workers.
    """
    sections = read_params_file(config)
    spec, spec_text = load_spec(spec_path, sections)
    draws = spec.draws()
    _check_first_draw(spec, draws, sections)
    for line in draw_warnings(spec, draws, sections):
        print(f"hydro-campaign: warning: {line}", file=sys.stderr)
    identity = {"spec": spec_text, "params_file": Path(config).read_text()}
    store = ResultStore(out, identity)
    results = store.done()
    tasks: list[Task] = []
    for d, draw in enumerate(draws):
        overrides = spec.overrides(draw, sections)
        for controller in spec.controllers:
            rid = run_id(d, controller)
            if rid not in results:
                tasks.append((rid, controller, overrides))
    total = len(draws) * len(spec.controllers)
    bar = Progress(total, total - len(tasks)) if progress else None

    def on_result(rid: str, result: dict[str, Any]) -> None:
        store.save(rid, result)
        results[rid] = result
        if bar is not None:
            bar.tick(result["status"] == STATUS_OK)

    if tasks:
        if workers == 0 and scheduler is None:
            lost = _run_serial(tasks, sections, spec.duration, on_result)
        else:
            lost = _run_dask(tasks, sections, spec.duration, on_result, scheduler, workers or (os.cpu_count() or 1))
    else:
        lost = []
    rows = write_runs_csv(out / "runs.csv", spec, draws, results)
    from hydro_analysis.campaign_report import write_report

    write_report(out, spec, rows, draws, sections, Path(config), spec_path)
    if lost:
        raise CampaignError(f"{len(lost)} run(s) lost to dead workers ({', '.join(lost[:3])}...); run the same "
                            "command again to finish them")
    return results


def draw_warnings(spec: CampaignSpec, draws: list[dict[str, Any]], sections: dict[str, dict[str, Any]]) -> list[str]:
    """Each set-up warning (:func:`~hydro_controller.setup_check.setup_warnings`) of the draws, once,
    with how many draws it concerns."""
    from hydro_common.params_file import node_params
    from hydro_controller.setup_check import setup_warnings

    counts: dict[str, int] = {}
    for draw in draws:
        merged = {node: dict(values) for node, values in sections.items()}
        for node, values in spec.overrides(draw, sections).items():
            merged.setdefault(node, {}).update(values)
        for line in setup_warnings(node_params(merged, "controller"), node_params(merged, "plant")):
            counts[line] = counts.get(line, 0) + 1
    return [f"{line} ({count} of {len(draws)} draws)" for line, count in counts.items()]


def _check_first_draw(spec: CampaignSpec, draws: list[dict[str, Any]], sections: dict[str, dict[str, Any]]) -> None:
    """Build plant and controllers of draw 0 here, so a params-file error stops the campaign at once."""
    from hydro_common.params_file import node_params
    from hydro_controller.factory import make_controller
    from hydro_plant.plant import HydraulicManipulatorPlant

    if not draws:
        raise ConfigError("parameters", "the spec gives no draw")
    merged = {node: dict(values) for node, values in sections.items()}
    for node, values in spec.overrides(draws[0], sections).items():
        merged.setdefault(node, {}).update(values)
    try:
        HydraulicManipulatorPlant(node_params(merged, "plant"))
    except ConfigError as exc:
        if not any(exc.key.endswith(p.name) for p in spec.parameters):
            raise  # the params file is wrong whatever is drawn
    for controller in spec.controllers:
        make_controller(node_params(merged, "controller"), controller)


def csv_header(spec: CampaignSpec) -> list[str]:
    """The columns of ``runs.csv``."""
    joints = list(spec.joint_names)
    return (["draw", "controller", *spec.columns()] + [f"rms_after_startup.{j}" for j in joints]
            + [f"max_abs.{j}" for j in joints] + ["wall_s", "status"])


def write_runs_csv(path: Path, spec: CampaignSpec, draws: list[dict[str, Any]],
                   results: dict[str, dict[str, Any]]) -> list[dict[str, Any]]:
    """Write ``runs.csv`` (draw order, then the spec's controller order; floats exact, as ``repr``)
    and return its rows (finished runs only)."""
    n = len(spec.joint_names)
    rows: list[dict[str, Any]] = []
    for d, draw in enumerate(draws):
        for controller in spec.controllers:
            result = results.get(run_id(d, controller))
            if result is None:
                continue
            row: dict[str, Any] = {"draw": d, "controller": controller, **draw}
            for key in ("rms_after_startup", "max_abs"):
                values = result[key] or [math.nan] * n
                row.update({f"{key}.{j}": float(v) for j, v in zip(spec.joint_names, values, strict=True)})
            row["wall_s"] = result["wall_s"]
            row["status"] = result["status"]
            rows.append(row)
    tmp = path.with_name(path.name + ".tmp")
    with tmp.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=csv_header(spec))
        writer.writeheader()
        for row in rows:
            writer.writerow({k: (repr(v) if isinstance(v, float) else v) for k, v in row.items()})
    os.replace(tmp, path)
    return rows


def read_runs_csv(path: Path) -> list[dict[str, str]]:
    """The rows of a ``runs.csv`` as strings (for comparisons and tools)."""
    with Path(path).open(newline="") as f:
        return list(csv.DictReader(f))


def params_file_text(sections: dict[str, dict[str, Any]]) -> str:
    """A ROS 2 params file (``node: ros__parameters: ...``, nested names) of flat ``sections``."""
    doc: dict[str, Any] = {}
    for node, values in sections.items():
        tree: dict[str, Any] = {}
        for key, value in values.items():
            parts = key.split(".")
            branch = tree
            for part in parts[:-1]:
                branch = branch.setdefault(part, {})
            branch[parts[-1]] = _plain(value)
        doc[node] = {"ros__parameters": tree}
    return yaml.safe_dump(doc, sort_keys=False, default_flow_style=None, width=120)


def _plain(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return [_plain(v) for v in value.tolist()]
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value


def _positive_workers(text: str) -> int:
    value = int(text)
    if value < 0:
        raise argparse.ArgumentTypeError("must be >= 0")
    return value


@console
def main(argv: Iterable[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="hydro-campaign", description=__doc__.splitlines()[0])
    parser.add_argument("--config", required=True, type=Path, help="ROS 2 params file of the base scenario")
    parser.add_argument("--spec", required=True, type=Path,
                        help="campaign spec (YAML; see hydro_analysis.campaign_spec)")
    parser.add_argument("--out", required=True, type=Path, help="results folder (resumed when it holds this campaign)")
    parser.add_argument("--scheduler", default=None, help="address of a running dask-distributed scheduler, "
                        "e.g. tcp://127.0.0.1:8786 (default: a local cluster)")
    parser.add_argument("--workers", type=_positive_workers, default=None,
                        help="local cluster worker processes (default: one per core; 0: serial, no Dask)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    args = parser.parse_args(None if argv is None else list(argv))
    if args.scheduler and args.workers is not None:
        parser.error("--workers sizes the local cluster; it cannot be used with --scheduler")
    try:
        results = run_campaign(args.config, args.spec, args.out, args.scheduler, args.workers, not args.quiet)
    except ConfigError as exc:
        print(f"hydro-campaign: {exc}", file=sys.stderr)
        return 2
    except HydroError as exc:
        print(f"hydro-campaign: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("\nhydro-campaign: interrupted; finished runs are kept, run the same command to resume",
              file=sys.stderr)
        return 130
    bad = sum(1 for r in results.values() if r["status"] != STATUS_OK)
    print(f"{len(results)} runs ({bad} not ok); wrote {args.out / 'runs.csv'} and {args.out / 'report.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
