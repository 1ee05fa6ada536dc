"""A results folder -> the paper's tables (markdown) and figures (PNG), written atomically into the folder.

Each cell pools every episode of every seed of a variant on a task, as the paper's 20/80 percentile bands do:
mean with 20th and 80th percentiles of the normalised reward (x 1000 / episode steps), and the ratio of the
mean to the true model's on the same task where the experiment has one.
"""

from __future__ import annotations

import dataclasses
import io
import json
from pathlib import Path
from typing import Any

from mbrl_gym.common.io import atomic_write_bytes, atomic_write_json, atomic_write_text
from mbrl_gym.common.plotting import draw_percentile_range, pyplot
from mbrl_gym.common.stats import percentiles
from mbrl_gym.experiments.paper import PAPER_RESULTS
from mbrl_gym.planning.config import TRUE_MODEL

REPORT_FILES = ("report.md", "report.json", "figure.png", "figure_task.png", "figure_mse.png")


@dataclasses.dataclass
class Report:
    """The numbers of a report.

    Attributes:
        experiment: the experiment's name.
        meta: its ``paper_ref``, ``description``, ``x_label``, ``x_log`` (from ``experiment.json``, if any).
        tasks: tasks in order.
        variants: per variant label: ``model``, ``series``, ``x``.
        cells: ``cells[variant][task]``: ``score`` and ``task_score`` (mean/p20/p80/min/max over seeds x
            episodes), ``ratio_to_true`` (mean / the true model's mean, or None), ``trajectory_mse`` and
            ``one_step_mse`` (over seeds, of the best checkpoint; None for the true model),
            ``reward_discrepancy`` (over seeds, each run's mean over its executed steps of the planning model's
            predicted reward less the simulator's; None where the runs do not record it), ``runs``, ``episodes``.
        datasets: per task, the dataset's per-snapshot rollout score means (from a run's record), if known.
        failed: ids of failed runs with their error.
        markdown: the tables.
        paper: the paper's numbers of the same study, where it publishes them (``PAPER_RESULTS``):
            ``table`` (where in the paper) and ``cells[variant][task]`` with ``p20``, ``mean``, ``p80`` of
            dm_control's reward; empty otherwise.
    """

    experiment: str
    meta: dict[str, Any]
    tasks: list[str]
    variants: dict[str, dict[str, Any]]
    cells: dict[str, dict[str, dict[str, Any]]]
    datasets: dict[str, list[dict[str, Any]]]
    failed: dict[str, str]
    markdown: str = ""
    paper: dict[str, Any] = dataclasses.field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def _load_runs(results_dir: Path) -> tuple[dict[str, Any], list[dict[str, Any]], dict[str, str]]:
    runs_dir = results_dir / "runs"
    if not runs_dir.is_dir():
        raise FileNotFoundError(f"{results_dir} has no runs/ folder: not an experiment's results folder")
    header: dict[str, Any] = {}
    if (results_dir / "experiment.json").exists():
        header = json.loads((results_dir / "experiment.json").read_text())
    wanted = set(header.get("run_ids", [])) or None
    runs, failed = [], {}
    for path in sorted(runs_dir.glob("*.json")):
        record = json.loads(path.read_text())
        run_id = record.get("run_id", path.stem)
        if wanted is not None and run_id not in wanted:
            continue  # left over from an earlier version of the experiment
        if path.name.endswith(".error.json"):
            failed[run_id] = f"{record.get('stage', '?')}: {record.get('error', '?')}"
        elif record.get("status") == "done":
            runs.append(record)
    return header, runs, failed


def _true_reference(variant: dict[str, Any], variants: dict[str, dict[str, Any]]) -> str | None:
    """The true-model variant a learned one is compared with: the only one, or the one at the same x."""
    trues = [label for label, v in variants.items() if v["model"] == TRUE_MODEL]
    if len(trues) == 1:
        return trues[0]
    same_x = [label for label in trues if variants[label]["x"] == variant["x"]]
    return same_x[0] if len(same_x) == 1 else None


def build_report(results_dir: str | Path) -> Report:
    """The report's numbers from ``results_dir`` (as ``run_experiment`` writes it)."""
    root = Path(results_dir)
    header, runs, failed = _load_runs(root)
    experiment = header.get("experiment", {})
    if not runs and not failed:
        raise ValueError(f"{root} holds no finished runs yet")
    tasks = list(experiment.get("tasks") or dict.fromkeys(r["task"] for r in runs))
    variants: dict[str, dict[str, Any]] = {}
    for v in experiment.get("variants", []):
        variants[v["label"]] = {"model": v["model"], "series": v.get("series") or v["label"], "x": v.get("x")}
    for r in runs:
        variants.setdefault(r["variant"], {"model": r["model"], "series": r["series"], "x": r["x"]})
    grouped: dict[tuple[str, str], list[dict[str, Any]]] = {}
    datasets: dict[str, list[dict[str, Any]]] = {}
    for r in runs:
        grouped.setdefault((r["variant"], r["task"]), []).append(r)
        snapshots = r["metrics"].get("dataset_snapshots")
        train_task = r.get("train_task")
        if snapshots and train_task and train_task not in datasets:
            datasets[train_task] = [
                {"snapshot": s["snapshot"], "score": s["score"]["mean"], "task_score": s["task_score"]["mean"]}
                for s in snapshots
            ]
    cells: dict[str, dict[str, dict[str, Any]]] = {}
    for label in variants:
        for task in tasks:
            group = grouped.get((label, task))
            if not group:
                continue
            episodes = [e for r in group for e in r["metrics"]["episodes"]]
            cell: dict[str, Any] = {
                "score": percentiles([e["score"] for e in episodes]),
                "task_score": percentiles([e["task_score"] for e in episodes]),
                "runs": len(group),
                "episodes": len(episodes),
                "ratio_to_true": None,
            }
            for name in ("trajectory_mse", "one_step_mse"):
                values = [r["metrics"]["model"]["best"].get(name) for r in group if r["metrics"].get("model")]
                values = [v for v in values if v is not None]
                cell[name] = percentiles(values) if values else None
            gaps = [r["metrics"].get("reward_discrepancy_mean") for r in group]
            gaps = [g for g in gaps if g is not None]
            cell["reward_discrepancy"] = percentiles(gaps) if gaps else None
            cells.setdefault(label, {})[task] = cell
    for label, row in cells.items():
        reference = _true_reference(variants[label], variants) if variants[label]["model"] != TRUE_MODEL else None
        for task, cell in row.items():
            true_cell = cells.get(reference, {}).get(task) if reference else None
            if true_cell and true_cell["score"]["mean"] != 0:
                cell["ratio_to_true"] = cell["score"]["mean"] / true_cell["score"]["mean"]
    meta = {k: experiment.get(k) for k in ("paper_ref", "description", "x_label", "x_log", "quick", "seeds")}
    name = experiment.get("name") or (runs[0]["experiment"] if runs else root.name)
    report = Report(name, meta, tasks, variants, cells, datasets, failed, paper=_paper_cells(name))
    report.markdown = _markdown(report)
    return report


def _paper_cells(experiment: str) -> dict[str, Any]:
    if experiment not in PAPER_RESULTS:
        return {}
    table, cells = PAPER_RESULTS[experiment]
    return {
        "table": table,
        "cells": {
            label: {task: dict(zip(("p20", "mean", "p80"), values, strict=True)) for task, values in row.items()}
            for label, row in cells.items()
        },
    }


def _beside_paper(report: Report) -> list[str]:
    """Our dm_control reward and the paper's, cell by cell, in the paper's layout (rows: variants)."""
    paper = report.paper["cells"]
    lines = [
        f"## Beside the paper ({report.paper['table']}): dm_control reward, ours / the paper's",
        "",
        "| variant | " + " | ".join(report.tasks) + " |",
        "|---" * (len(report.tasks) + 1) + "|",
    ]
    for label in [*report.variants, *(label for label in paper if label not in report.variants)]:
        row = []
        for task in report.tasks:
            ours = report.cells.get(label, {}).get(task)
            theirs = paper.get(label, {}).get(task)
            row.append(f"{_fmt(ours['task_score']) if ours else '-'} / {_fmt(theirs)}")
        lines.append(f"| {label} | " + " | ".join(row) + " |")
    return [*lines, ""]


def _fmt(stats: dict[str, float] | None, digits: str = ".1f") -> str:
    if stats is None:
        return "-"
    return f"{stats['mean']:{digits}} [{stats['p20']:{digits}}, {stats['p80']:{digits}}]"


def _table(report: Report, metric: str, digits: str = ".1f", ratio: bool = False) -> list[str]:
    lines = ["| variant | " + " | ".join(report.tasks) + " |", "|---" * (len(report.tasks) + 1) + "|"]
    for label in report.variants:
        row = report.cells.get(label)
        if not row:
            continue
        cells = []
        for task in report.tasks:
            cell = row.get(task)
            if cell is None:
                cells.append("")
                continue
            text = _fmt(cell[metric], digits)
            if ratio and cell["ratio_to_true"] is not None:
                text += f" ({cell['ratio_to_true']:.2f}x true)"
            cells.append(text)
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return lines


def _markdown(report: Report) -> str:
    meta = report.meta
    title = f"# {report.experiment}" + (f" ({meta['paper_ref']})" if meta.get("paper_ref") else "")
    lines = [title, ""]
    if meta.get("description"):
        lines += [meta["description"], ""]
    if meta.get("quick"):
        lines += ["Quick (smoke-test) size: the numbers say the pipeline runs, not how the models compare.", ""]
    lines += [
        "Cells: mean [20th, 80th percentile] over seeds x episodes; normalised so an episode's maximum is 1000.",
        "",
        "## Normalised reward (the planner's reward)",
        "",
        *_table(report, "score", ratio=True),
        "",
        "## Normalised dm_control task reward",
        "",
        *_table(report, "task_score"),
        "",
    ]
    if any(c.get("trajectory_mse") for row in report.cells.values() for c in row.values()):
        lines += [
            "## Model: 0.5 s trajectory MSE (normalised by the data variance; best checkpoint, over seeds)",
            "",
            *_table(report, "trajectory_mse", digits=".4g"),
            "",
        ]
    if any(c.get("reward_discrepancy") for row in report.cells.values() for c in row.values()):
        lines += [
            "## Reward discrepancy: the model's predicted less the simulator's reward per executed step (over seeds)",
            "",
            "Positive: the model promises more than the simulator gives, the plans exploit it.",
            "",
            *_table(report, "reward_discrepancy", digits="+.4f"),
            "",
        ]
    if report.paper:
        lines += _beside_paper(report)
    if report.datasets:
        lines += [
            "## Datasets: mean rollout score per snapshot",
            "",
            "| task | " + " | ".join(f"snapshot {s['snapshot']}" for s in next(iter(report.datasets.values()))) + " |",
        ]
        lines.append("|---" * (1 + len(next(iter(report.datasets.values())))) + "|")
        for task, snapshots in report.datasets.items():
            lines.append(f"| {task} | " + " | ".join(f"{s['score']:.1f}" for s in snapshots) + " |")
        lines.append("")
    if report.failed:
        lines += ["## Failed runs", ""] + [f"- `{run_id}`: {error}" for run_id, error in report.failed.items()] + [""]
    lines += [
        "Figures: `figure.png` (the planner's reward), `figure_task.png` (dm_control's), `figure_mse.png` (model MSE,"
        " where variants have an x value).",
        "",
    ]
    return "\n".join(lines)


def _plot(report: Report, metric: str, ylabel: str, log_y: bool = False) -> bytes | None:
    plt = pyplot()
    tasks = [t for t in report.tasks if any(t in row and row[t].get(metric) for row in report.cells.values())]
    if not tasks:
        return None
    lines = all(v["x"] is not None for v in report.variants.values() if v["model"] != TRUE_MODEL)
    columns = min(4, len(tasks))
    rows = -(-len(tasks) // columns)
    fig, axes = plt.subplots(rows, columns, figsize=(4.2 * columns, 3.4 * rows), squeeze=False)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    series = list(dict.fromkeys(v["series"] for v in report.variants.values()))
    color = {s: colors[i % len(colors)] for i, s in enumerate(series)}
    for ax, task in zip(axes.flat, tasks, strict=False):
        if lines:
            _draw_lines(ax, report, task, metric, series, color)
        else:
            _draw_bars(ax, report, task, metric, color)
        if log_y:
            ax.set_yscale("log")
        ax.set_title(task)
        ax.set_ylabel(ylabel)
    for ax in list(axes.flat)[len(tasks) :]:
        ax.set_visible(False)
    if lines:
        handles, labels = axes.flat[0].get_legend_handles_labels()
        unique = dict(zip(labels, handles, strict=True))
        fig.legend(unique.values(), unique.keys(), loc="lower center", ncol=len(unique), frameon=False)
    fig.suptitle(f"{report.experiment}" + (f" ({report.meta['paper_ref']})" if report.meta.get("paper_ref") else ""))
    fig.tight_layout(rect=(0, 0.07 if lines else 0, 1, 1))
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=110)
    plt.close(fig)
    return buffer.getvalue()


def _draw_lines(ax: Any, report: Report, task: str, metric: str, series: list[str], color: dict[str, Any]) -> None:
    """One line with a p20-p80 band per series over the variants' x; variants without x as horizontal bands."""
    for name in series:
        points = sorted(
            (v["x"], report.cells[label][task][metric])
            for label, v in report.variants.items()
            if v["series"] == name
            and task in report.cells.get(label, {})
            and report.cells[label][task].get(metric)
            and v["x"] is not None
        )
        flat = [
            report.cells[label][task][metric]
            for label, v in report.variants.items()
            if v["series"] == name
            and v["x"] is None
            and task in report.cells.get(label, {})
            and report.cells[label][task].get(metric)
        ]
        if points:
            xs = [p[0] for p in points]
            ax.plot(xs, [p[1]["mean"] for p in points], "o-", color=color[name], label=name)
            ax.fill_between(
                xs, [p[1]["p20"] for p in points], [p[1]["p80"] for p in points], color=color[name], alpha=0.2
            )
        for stats in flat:  # a baseline without an x value (the true model) spans the axis
            ax.axhline(stats["mean"], color=color[name], ls="--", label=name)
            ax.axhspan(stats["p20"], stats["p80"], color=color[name], alpha=0.12)
    if report.meta.get("x_log"):
        ax.set_xscale("log")
    ax.set_xlabel(report.meta.get("x_label") or "x")


def _draw_bars(ax: Any, report: Report, task: str, metric: str, color: dict[str, Any]) -> None:
    """One bar per variant with p20-p80 error bars."""
    labels = [label for label in report.variants if task in report.cells.get(label, {})]
    stats = [report.cells[label][task][metric] for label in labels]
    ax.bar(
        range(len(labels)),
        [s["mean"] for s in stats],
        color=[color[report.variants[label]["series"]] for label in labels],
    )
    draw_percentile_range(ax, range(len(labels)), [s["p20"] for s in stats], [s["p80"] for s in stats], color="k")
    ax.set_xticks(range(len(labels)), labels, rotation=35, ha="right", fontsize=7)


def write_report(results_dir: str | Path) -> Report:
    """Build the report of ``results_dir`` and write ``report.md``, ``report.json``, ``figure.png`` (the planner's
    reward), ``figure_task.png`` (dm_control's) and (where variants have x values and models) ``figure_mse.png``
    into it, each atomically."""
    root = Path(results_dir)
    report = build_report(root)
    atomic_write_text(root / "report.md", report.markdown)
    atomic_write_json(root / "report.json", report.to_dict())
    for name, metric, label in (
        ("figure.png", "score", "normalised reward"),
        # the paper's figures plot the task's own reward, which a surrogate-planned task (ball_in_cup's sparse
        # catch, finger's spin threshold) can score far below the planner's reward
        ("figure_task.png", "task_score", "dm_control reward (normalised)"),
    ):
        figure = _plot(report, metric, label)
        if figure is not None:
            atomic_write_bytes(root / name, figure)
    if any(v["x"] is not None for v in report.variants.values()):
        mse = _plot(report, "trajectory_mse", "0.5 s trajectory MSE", log_y=True)
        if mse is not None:
            atomic_write_bytes(root / "figure_mse.png", mse)
    return report
