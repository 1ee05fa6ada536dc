"""Compare `mbrl-gym learn` runs: each episode's score against environment steps, as a table and a plot.

Give each run as LABEL=FOLDER (several folders per label are seeds: the table shows each, the plot their
mean and range), and optional reference lines as NAME=SCORE; both split at the last "=", so a label may hold one
("H = 10=runs/learn/h10-seed0"):

    python examples/compare_learning_runs.py \
        "early stop=runs/learn/cold-cartpole-swingup-seed0" "early stop=runs/learn/cold-cartpole-swingup-seed1" \
        "final weights=runs/learn/last-cartpole-swingup-seed0" --reference "true model=845" --out curves.png

Scores are dm_control's reward (normalised to 1000) of each episode the agent acted in (random or MPC), read
from the run folder's ``episodes/`` (or from a run's ``agent_state.json``, given instead of its folder);
episodes from an initial dataset are left out. Unfinished runs show the episodes they have.
"""

from __future__ import annotations

import argparse
import json
from collections import defaultdict
from pathlib import Path

import numpy as np

from mbrl_gym.common.plotting import pyplot, save_figure
from mbrl_gym.data.episode import Episode


def episode_scores(run_dir: str | Path) -> list[float]:
    """The task score of every episode the agent acted in, in order, from a run folder's episodes or from its
    ``agent_state.json`` alone (the small record docs/results-data keeps of runs whose folders are gone)."""
    if Path(run_dir).suffix == ".json":
        rounds = json.loads(Path(run_dir).read_text())["rounds"]
        return [float(score) for row in rounds for score in row["task_scores"]]
    folder = Path(run_dir) / "episodes"
    if not folder.is_dir():
        raise FileNotFoundError(
            f"{run_dir} has no episodes/ folder: give an `mbrl-gym learn` run folder or its agent_state.json"
        )
    episodes = [Episode.from_npz(path) for path in sorted(folder.glob("episode_*.npz"))]
    return [float(e.metadata["task_score"]) for e in episodes if "source" not in e.metadata]


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("runs", nargs="+", metavar="LABEL=FOLDER")
    parser.add_argument("--reference", action="append", default=[], metavar="NAME=SCORE", help="a horizontal line")
    parser.add_argument("--steps-per-episode", type=int, default=1000, help="environment steps of one episode")
    parser.add_argument("--out", default="learning_curves.png")
    args = parser.parse_args(argv)

    groups: dict[str, list[list[float]]] = defaultdict(list)
    for item in args.runs:
        label, sep, folder = item.rpartition("=")
        if not sep or not label or not folder:
            parser.error(f"give runs as LABEL=FOLDER, got {item!r}")
        try:
            groups[label].append(episode_scores(folder))
        except (FileNotFoundError, KeyError, ValueError) as error:
            parser.error(f"run {item!r}: cannot read its scores ({error})")
    references = []
    for item in args.reference:
        name, _, score = item.rpartition("=")
        try:
            references.append((name, float(score)))
        except ValueError:
            parser.error(f"give references as NAME=SCORE with a number, got {item!r}")
    width = max(len(scores) for runs in groups.values() for scores in runs)
    print("| run | " + " | ".join(str(k + 1) for k in range(width)) + " |")
    print("|---" * (width + 1) + "|")
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7, 3.6))
    for label, runs in groups.items():
        for i, scores in enumerate(runs):
            cells = [f"{s:.1f}" for s in scores] + [""] * (width - len(scores))
            print(f"| {label}, run {i + 1} | " + " | ".join(cells) + " |")
        shortest = min(len(s) for s in runs)
        table = np.array([s[:shortest] for s in runs])
        steps = args.steps_per_episode * np.arange(1, shortest + 1)
        (line,) = ax.plot(steps, table.mean(0), "o-", label=f"{label} (mean of {len(runs)})")
        if len(runs) > 1:
            ax.fill_between(steps, table.min(0), table.max(0), color=line.get_color(), alpha=0.2)
    for name, score in references:
        ax.axhline(score, linestyle="--", color="0.4")
        ax.annotate(name, (ax.get_xlim()[0], score), xytext=(4, 3), textcoords="offset points", fontsize=8)
    ax.set_xlabel("environment steps")
    ax.set_ylabel("episode score (dm_control reward)")
    ax.set_ylim(0, 1000)
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    save_figure(fig, args.out)
    print(f"plot in {args.out}")
    return {"scores": {label: runs for label, runs in groups.items()}, "plot": args.out}


if __name__ == "__main__":
    main()
