"""The report of a campaign: ``report.md``, its figures and the worst cases' params files.

* ``rms_by_joint.png``: box plots of the RMS tracking error after start-up per joint, one box per
  controller;
* ``ratio_by_joint.png``: box plots per joint of the RMS ratio of the spec's first controller to its
  second (C1/C2 when the spec lists ``mrbfnn_rise`` then ``feedback_linearization``); below 1 the
  first is better;
* ``ratio_vs_parameters.png``: that ratio against every sampled parameter entry, one panel each;
* ``sensitivity.png``: which sampled parameter explains how much of the first controller's error
  and of the ratio (:func:`sensitivity`);
* ``report.md``: the summary tables (median, 90th percentile and worst RMS; per parameter entry,
  the ratio in the lower and upper third of its range), the parameters ranked by what they explain,
  and the worst cases;
* ``worst/draw-NNNNN.yaml``: the full params file of each worst case, rerun alone by the
  ``hydro-sim`` command the report gives next to it.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from hydro_analysis.campaign_spec import CampaignSpec
from hydro_analysis.figures import DISPLAY_NAMES

#: How many worst cases the report lists per criterion.
WORST_COUNT = 3


def _metric(rows: list[dict[str, Any]], controller: str, joint: str, key: str = "rms_after_startup"
            ) -> dict[int, float]:
    """``{draw: value}`` of one controller and joint (NaN for a run that is not ok)."""
    return {r["draw"]: float(r[f"{key}.{joint}"]) for r in rows if r["controller"] == controller}


def _ratios(rows: list[dict[str, Any]], spec: CampaignSpec, joint: str) -> dict[int, float]:
    a = _metric(rows, spec.controllers[0], joint)
    b = _metric(rows, spec.controllers[1], joint)
    return {d: a[d] / b[d] for d in a if d in b and b[d] > 0.0}


def _finite(values: Any) -> np.ndarray:
    v = np.asarray(list(values), dtype=float)
    finite: np.ndarray = v[np.isfinite(v)]
    return finite


def _label(controller: str) -> str:
    return DISPLAY_NAMES.get(controller, controller)


def _ratio_name(spec: CampaignSpec) -> str:
    a, b = spec.controllers[0], spec.controllers[1]
    if (a, b) == ("mrbfnn_rise", "feedback_linearization"):
        return "C1/C2"
    return f"{a}/{b}"


def _log_if_positive(ax: Any, data: list[np.ndarray]) -> None:
    """Log scale when there is something positive to show (runs shorter than the start-up have no RMS)."""
    if any(np.any(d > 0.0) for d in data):
        ax.set_yscale("log")


def _figures(out: Path, spec: CampaignSpec, rows: list[dict[str, Any]]) -> list[str]:
    joints = list(spec.joint_names)
    names = []
    fig, axes = plt.subplots(1, len(joints), figsize=(4 * len(joints), 4), squeeze=False)
    for ax, joint in zip(axes[0], joints, strict=True):
        data = [1e3 * _finite(_metric(rows, c, joint).values()) for c in spec.controllers]
        ax.boxplot([d if d.size else [math.nan] for d in data], showfliers=True)
        ax.set_xticks(range(1, len(spec.controllers) + 1), [_label(c).split(":")[0] for c in spec.controllers],
                      rotation=20)
        ax.set_title(joint)
        ax.set_ylabel("RMS error after start-up [mrad]")
        _log_if_positive(ax, data)
    fig.suptitle(f"{len({r['draw'] for r in rows})} draws: RMS tracking error per joint")
    fig.tight_layout()
    fig.savefig(out / "rms_by_joint.png", dpi=110)
    plt.close(fig)
    names.append("rms_by_joint.png")
    if len(spec.controllers) < 2:
        return names
    ratio = _ratio_name(spec)
    fig, ax = plt.subplots(figsize=(1.8 * len(joints) + 2, 4))
    data = [_finite(_ratios(rows, spec, j).values()) for j in joints]
    ax.boxplot([d if d.size else [math.nan] for d in data])
    ax.set_xticks(range(1, len(joints) + 1), joints)
    ax.axhline(1.0, color="k", lw=0.8, ls="--")
    _log_if_positive(ax, data)
    ax.set_ylabel(f"RMS ratio {ratio} (below 1: {spec.controllers[0]} better)")
    fig.tight_layout()
    fig.savefig(out / "ratio_by_joint.png", dpi=110)
    plt.close(fig)
    names.append("ratio_by_joint.png")
    cols = _varying(spec, rows)
    if cols:
        ncol = min(3, len(cols))
        nrow = math.ceil(len(cols) / ncol)
        fig, axes = plt.subplots(nrow, ncol, figsize=(4.2 * ncol, 3.3 * nrow), squeeze=False)
        by_draw = {r["draw"]: r for r in rows}
        for ax, col in zip(axes.flat, cols, strict=False):
            for joint in joints:
                r = _ratios(rows, spec, joint)
                x = [float(by_draw[d][col]) for d in r]
                ax.scatter(x, list(r.values()), s=8, label=joint)
            ax.axhline(1.0, color="k", lw=0.8, ls="--")
            _log_if_positive(ax, [_finite(_ratios(rows, spec, j).values()) for j in joints])
            ax.set_xlabel(col, fontsize=8)
            ax.set_ylabel(ratio)
        for ax in list(axes.flat)[len(cols):]:
            ax.set_visible(False)
        axes.flat[0].legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(out / "ratio_vs_parameters.png", dpi=110)
        plt.close(fig)
        names.append("ratio_vs_parameters.png")
    return names


def _varying(spec: CampaignSpec, rows: list[dict[str, Any]]) -> list[str]:
    """The sampled columns whose value differs between draws (a factor of 1.0 of ``of:`` does not)."""
    return [c for c in spec.columns() if len({float(r[c]) for r in rows}) > 1]


def _fmt(v: float, scale: float = 1e3) -> str:
    return "n/a" if not math.isfinite(v) else f"{scale * v:.3g}"


def _summary_table(spec: CampaignSpec, rows: list[dict[str, Any]]) -> list[str]:
    joints = list(spec.joint_names)
    lines = ["| controller | runs ok | " + " | ".join(f"{j} median / p90 / worst" for j in joints) + " |",
             "|---" * (2 + len(joints)) + "|"]
    for c in spec.controllers:
        mine = [r for r in rows if r["controller"] == c]
        ok = sum(1 for r in mine if r["status"] == "ok")
        cells = []
        for j in joints:
            v = _finite(_metric(rows, c, j).values())
            cells.append(" / ".join(_fmt(x) for x in (np.median(v), np.percentile(v, 90), v.max()))
                         if v.size else "n/a")
        lines.append(f"| {c} | {ok}/{len(mine)} | " + " | ".join(cells) + " |")
    lines.append("")
    lines.append("RMS tracking error after start-up, in mrad (t >= 7 s).")
    return lines


def _ratio_tables(spec: CampaignSpec, rows: list[dict[str, Any]]) -> list[str]:
    joints = list(spec.joint_names)
    ratio = _ratio_name(spec)
    lines = [f"| joint | median {ratio} | draws with {spec.controllers[0]} better |", "|---|---|---|"]
    for j in joints:
        r = _finite(_ratios(rows, spec, j).values())
        better = f"{int(np.sum(r < 1.0))}/{r.size}" if r.size else "n/a"
        lines.append(f"| {j} | {_fmt(float(np.median(r)), 1.0) if r.size else 'n/a'} | {better} |")
    cols = _varying(spec, rows)
    if not cols:
        return lines
    by_draw = {r["draw"]: r for r in rows}
    lines += ["", f"Median {ratio} per joint where each parameter entry lies in the lower and the upper third "
              f"of its drawn values, and in brackets the share of those draws where {spec.controllers[0]} is "
              "better (where the advantage holds, and where not):", "",
              "| parameter | range of the third | " + " | ".join(joints) + " |",
              "|---" * (2 + len(joints)) + "|"]
    for col in cols:
        drawn = np.array([float(by_draw[d][col]) for d in sorted(by_draw)])
        lo, hi = (float(x) for x in np.percentile(drawn, [100 / 3, 200 / 3]))
        for name, low, high in (("lower", -math.inf, lo), ("upper", hi, math.inf)):
            cells = []
            span: list[float] = []
            for j in joints:
                ratios = _ratios(rows, spec, j)
                inside = [d for d in ratios if low <= float(by_draw[d][col]) <= high]
                sel = [ratios[d] for d in inside if math.isfinite(ratios[d])]
                span += [float(by_draw[d][col]) for d in inside]
                share = 100.0 * sum(1 for x in sel if x < 1.0) / len(sel) if sel else 0.0
                cells.append(f"{np.median(sel):.3g} ({share:.0f} %)" if sel else "n/a")
            rng = f"{min(span):.4g} .. {max(span):.4g}" if span else "n/a"
            lines.append(f"| {col} | {name}: {rng} | " + " | ".join(cells) + " |")
    return lines


def sensitivity(spec: CampaignSpec, rows: list[dict[str, Any]]) -> dict[str, dict[str, float]]:
    """Spearman's rank correlation (``scipy.stats.spearmanr``) of every sampled parameter entry with
    the first controller's RMS error and with the ratio to the second, per joint, over the runs the
    campaign has: ``{parameter: {"<target>.<joint>": rho}}``, targets ``error`` and ``ratio``. ``rho**2``
    is the share of the rank variance of the target that the parameter explains alone (the draws
    are independent, so the shares of different parameters add up to at most about 1). NaN where a
    parameter or a target does not vary."""
    from scipy.stats import spearmanr  # type: ignore[import-untyped]

    joints = list(spec.joint_names)
    by_draw = {r["draw"]: r for r in rows}
    targets: dict[str, dict[int, float]] = {}
    for j in joints:
        targets[f"error.{j}"] = _metric(rows, spec.controllers[0], j)
        if len(spec.controllers) >= 2:
            targets[f"ratio.{j}"] = _ratios(rows, spec, j)
    out: dict[str, dict[str, float]] = {}
    for col in spec.columns():
        out[col] = {}
        for name, values in targets.items():
            draws = [d for d, v in values.items() if math.isfinite(v) and d in by_draw]
            x = np.array([float(by_draw[d][col]) for d in draws])
            y = np.array([values[d] for d in draws])
            if x.size < 3 or np.ptp(x) == 0.0 or np.ptp(y) == 0.0:
                out[col][name] = math.nan
                continue
            out[col][name] = float(spearmanr(x, y).statistic)
    return out


def _explained(rho: dict[str, float], target: str) -> float:
    """Mean over the joints of ``rho**2`` for ``target`` (``error`` or ``ratio``); NaN counts as 0."""
    values = [0.0 if math.isnan(v) else v * v for k, v in rho.items() if k.startswith(target + ".")]
    return float(np.mean(values)) if values else math.nan


def _sensitivity_section(out: Path, spec: CampaignSpec, rows: list[dict[str, Any]]) -> tuple[list[str], str | None]:
    """The report's ranking of the sampled parameters, and its figure (None without parameters)."""
    cols = _varying(spec, rows)
    if not cols or len(rows) < 3:
        return [], None
    rho = sensitivity(spec, rows)
    n_draws = len({r["draw"] for r in rows})
    first = _label(spec.controllers[0])
    two = len(spec.controllers) >= 2
    ratio = _ratio_name(spec) if two else ""
    joints = list(spec.joint_names)
    order = sorted(cols, key=lambda c: -_explained(rho[c], "error"))
    lines = ["## Which parameter matters", "",
             f"Spearman's rank correlation rho (`scipy.stats.spearmanr`) of each sampled parameter with "
             f"{first}'s RMS error" + (f" and with {ratio}" if two else "") + ", per joint, over the runs above; "
             "rho^2 is the share of the target's rank variance the parameter explains alone (the draws are "
             "independent). Ranked by what it explains of the error, the mean of rho^2 over the joints. With "
             f"{n_draws} draws, |rho| below about {2.0 / math.sqrt(max(n_draws - 1, 1)):.2f} (2 / sqrt(draws - 1)) is "
             "within what chance alone gives:", "",
             "| parameter | explains of the error | rho with the error (" + " / ".join(joints) + ") |"
             + (f" explains of {ratio} | rho with {ratio} |" if two else ""),
             "|---" * (5 if two else 3) + "|"]
    for c in order:
        def cells(target: str, col: str = c) -> str:
            return " / ".join("n/a" if math.isnan(rho[col][f"{target}.{j}"]) else f"{rho[col][f'{target}.{j}']:+.2f}"
                              for j in joints)
        row = f"| {c} | {100 * _explained(rho[c], 'error'):.0f} % | {cells('error')} |"
        if two:
            row += f" {100 * _explained(rho[c], 'ratio'):.0f} % | {cells('ratio')} |"
        lines.append(row)
    fig, axes = plt.subplots(1, 2 if two else 1, figsize=(11 if two else 6, 0.45 * len(cols) + 1.5), squeeze=False)
    for ax, target, title in zip(axes[0], ("error", "ratio"), (f"{first} RMS error", ratio), strict=False):
        shares = {c: 100 * _explained(rho[c], target) for c in cols}
        ranked = sorted(cols, key=shares.__getitem__)
        ax.barh(range(len(ranked)), [shares[c] for c in ranked], color="tab:blue")
        ax.set_yticks(range(len(ranked)), ranked, fontsize=8)
        ax.set_xlabel("rank variance explained, mean over joints [%]")
        ax.set_title(title)
    fig.tight_layout()
    name = "sensitivity.png"
    fig.savefig(out / name, dpi=110)
    plt.close(fig)
    return lines, name


def _worst(spec: CampaignSpec, rows: list[dict[str, Any]]) -> list[tuple[str, int, str]]:
    """``(criterion, draw, controller)`` of the worst cases, most severe first, no draw twice."""
    joints = list(spec.joint_names)
    picks: list[tuple[str, int, str]] = []
    seen: set[tuple[int, str]] = set()

    def worst_rms(r: dict[str, Any]) -> float:
        v = [float(r[f"rms_after_startup.{j}"]) for j in joints]
        return math.inf if r["status"] != "ok" or not all(map(math.isfinite, v)) else max(v)

    for c in spec.controllers:
        mine = sorted((r for r in rows if r["controller"] == c), key=worst_rms, reverse=True)
        for r in mine[:WORST_COUNT]:
            if (r["draw"], c) not in seen:
                seen.add((r["draw"], c))
                picks.append((f"largest RMS of {c}", r["draw"], c))
    if len(spec.controllers) >= 2:
        worst_ratio: dict[int, float] = {}
        for j in joints:
            for d, v in _ratios(rows, spec, j).items():
                if math.isfinite(v):
                    worst_ratio[d] = max(worst_ratio.get(d, 0.0), v)
        for d in sorted(worst_ratio, key=worst_ratio.__getitem__, reverse=True)[:WORST_COUNT]:
            if worst_ratio[d] > 1.0 and (d, spec.controllers[0]) not in seen:
                seen.add((d, spec.controllers[0]))
                picks.append((f"{_ratio_name(spec)} worst ({worst_ratio[d]:.3g})", d, spec.controllers[0]))
    return picks


def write_report(out: Path, spec: CampaignSpec, rows: list[dict[str, Any]], draws: list[dict[str, Any]],
                 sections: dict[str, dict[str, Any]], config: Path, spec_path: Path) -> Path:
    """Write ``report.md``, the figures and ``worst/`` into ``out``; returns the report's path."""
    from hydro_analysis.campaign import params_file_text

    joints = list(spec.joint_names)
    figures = _figures(out, spec, rows) if rows else []
    runs_total = len(draws) * len(spec.controllers)
    lines = [f"# Campaign: {len(draws)} draws x {len(spec.controllers)} controllers", "",
             f"Params file `{config}`, spec `{spec_path}` (seed {spec.seed}, {spec.duration:g} s per run); "
             f"{len(rows)}/{runs_total} runs finished. Every draw runs each controller on the same plant.", "",
             "Spread parameters: " + ", ".join(
                 f"`{p.key}` {p.distribution} {list(p.args)}"
                 + (f" (joints {[e + 1 for e in p.entries if e is not None]})" if p.entries != (None,) else "")
                 for p in spec.parameters), "", *_summary_table(spec, rows), ""]
    if len(spec.controllers) >= 2 and rows:
        lines += [*_ratio_tables(spec, rows), ""]
    lines += [f"![{f}]({f})" for f in figures] + [""]
    ranking, figure = _sensitivity_section(out, spec, rows) if rows else ([], None)
    if ranking:
        lines += [*ranking, "", f"![{figure}]({figure})", ""]
    worst_dir = out / "worst"
    picks = _worst(spec, rows) if rows else []
    if picks:
        worst_dir.mkdir(exist_ok=True)
        lines += ["## Worst cases", "",
                  "Each line reruns the case alone with `hydro-sim` on its full params file (same metrics):", ""]
        by_key = {(r["draw"], r["controller"]): r for r in rows}
        for criterion, d, c in picks:
            merged = {node: dict(values) for node, values in sections.items()}
            for node, values in spec.overrides(draws[d], sections).items():
                merged.setdefault(node, {}).update(values)
            params = worst_dir / f"draw-{d:05d}.yaml"
            params.write_text(f"# campaign draw {d} of {spec_path} on {config}\n" + params_file_text(merged))
            r = by_key[(d, c)]
            rms = ", ".join(f"{j} {_fmt(float(r[f'rms_after_startup.{j}']))}" for j in joints)
            drawn = ", ".join(f"{k} = {draws[d][k]:.4g}" if isinstance(draws[d][k], float) else f"{k} = {draws[d][k]}"
                              for k in _varying(spec, rows))
            status = "" if r["status"] == "ok" else f" **{r['status']}**"
            lines += [f"- draw {d}, {c} ({criterion}): RMS [mrad] {rms}{status}; {drawn}",
                      f"  `hydro-sim --config {params} --controller {c} --duration {spec.duration:g} "
                      f"--out {out / 'rerun' / f'{d:05d}-{c}'} --quiet`"]
    report = out / "report.md"
    report.write_text("\n".join(lines) + "\n")
    return report
