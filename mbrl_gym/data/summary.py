"""Per-snapshot score summaries (the paper's Fig. 7: mean, 20th/80th percentile and max per dataset)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mbrl_gym.common.plotting import draw_percentile_range, pyplot, save_figure
from mbrl_gym.common.stats import percentiles


def snapshot_summary(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Group episode rows ``{"snapshot", "snapshot_step", "score", "task_score"}`` by snapshot."""
    out = []
    for snapshot in sorted({r["snapshot"] for r in rows}):
        mine = [r for r in rows if r["snapshot"] == snapshot]
        out.append(
            {
                "snapshot": int(snapshot),
                "timestep": int(mine[0]["snapshot_step"]),
                "episodes": len(mine),
                "score": percentiles([r["score"] for r in mine]),
                "task_score": percentiles([r["task_score"] for r in mine]),
            }
        )
    return out


def format_summary(summary: Sequence[dict[str, Any]], title: str) -> str:
    """A plain-text table of ``snapshot_summary``."""
    lines = [
        title,
        f"{'snapshot':>8s} {'timestep':>9s} {'episodes':>8s} {'mean':>7s} {'p20':>7s} {'p80':>7s} {'max':>7s}"
        f"  {'dm_control mean':>15s}",
    ]
    for s in summary:
        sc = s["score"]
        lines.append(
            f"{s['snapshot']:8d} {s['timestep']:9d} {s['episodes']:8d} {sc['mean']:7.1f} {sc['p20']:7.1f} "
            f"{sc['p80']:7.1f} {sc['max']:7.1f}  {s['task_score']['mean']:15.1f}"
        )
    return "\n".join(lines)


def plot_summary(summary: Sequence[dict[str, Any]], path: str | Path, title: str) -> None:
    """Mean with a 20-80 percentile bar and the max of the normalised score per snapshot, as a PNG."""
    plt = pyplot()

    x = np.arange(len(summary))
    fig, ax = plt.subplots(figsize=(5.5, 3.4))
    draw_percentile_range(
        ax, x, [s["score"]["p20"] for s in summary], [s["score"]["p80"] for s in summary], color="tab:blue"
    )
    ax.plot(x, [s["score"]["mean"] for s in summary], "o", color="tab:blue", label="mean (20-80 percentile)")
    ax.plot(x, [s["score"]["max"] for s in summary], "_", ms=16, mew=2, color="tab:red", label="max")
    ax.set_xticks(x, [f"{s['snapshot']}\n{s['timestep']:,}" for s in summary])
    ax.set_xlabel("snapshot / training timestep")
    ax.set_ylabel("normalised score")
    ax.set_ylim(0, 1000)
    ax.set_title(title)
    ax.legend(loc="upper left", fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    save_figure(fig, path)
