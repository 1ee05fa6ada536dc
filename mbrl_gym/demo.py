"""The whole pipeline on a small default: data -> model -> planning with it and with the simulator.

``mbrl-gym demo`` (and ``make demo``) runs ``run_demo``: collect a small multi-snapshot SAC
dataset on cartpole-swingup, train a small deterministic ensemble with the multi-step loss, plan
with it and with the true model, and print a side-by-side table. Every stage writes into its own
folder under ``out_dir`` and resumes there, so a second run only prints the table.
"""

from __future__ import annotations

import shutil
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from mbrl_gym.common.config import JsonConfig
from mbrl_gym.common.io import atomic_write_json
from mbrl_gym.common.plotting import pyplot, save_figure
from mbrl_gym.common.versions import library_versions, machine_record
from mbrl_gym.envs.task_spec import parse_task_name

if TYPE_CHECKING:
    from mbrl_gym.data import CollectResult
    from mbrl_gym.models.trainer import FitResult
    from mbrl_gym.planning.config import PlannerConfig


@dataclass(frozen=True)
class DemoConfig(JsonConfig):
    """Sizes of the demo's stages (defaults: 10-30 minutes on 2 CPU cores, docs/results.md).

    Attributes:
        task: the task.
        sac_timesteps: SAC training steps of the data-collecting agent.
        n_snapshots: agent snapshots rolled out into the dataset (the first acts almost at random).
        episodes_per_snapshot: recorded episodes per snapshot.
        model_updates: gradient updates of the ensemble.
        multi_step_horizon: H of the multi-step loss (None: Table 1's).
        n_members: ensemble members.
        eval_episodes: planned episodes per model.
        episode_s: length of the planned episodes, seconds (None: dm_control's).
        seed: seeds every stage.
    """

    task: str = "cartpole-swingup"
    sac_timesteps: int = 20_000
    n_snapshots: int = 3
    episodes_per_snapshot: int = 10
    model_updates: int = 3000
    multi_step_horizon: int | None = None
    n_members: int = 5
    eval_episodes: int = 1
    episode_s: float | None = None
    seed: int = 0

    def _validate(self) -> None:
        parse_task_name(self.task)  # ValueError naming an unknown task
        for name in ("sac_timesteps", "n_snapshots", "episodes_per_snapshot", "model_updates", "n_members"):
            if getattr(self, name) < 1:
                raise ValueError(f"DemoConfig.{name} must be >= 1, got {getattr(self, name)}")
        if self.eval_episodes < 1:
            raise ValueError(f"DemoConfig.eval_episodes must be >= 1, got {self.eval_episodes}")
        if self.multi_step_horizon is not None and self.multi_step_horizon < 1:
            raise ValueError(f"DemoConfig.multi_step_horizon must be >= 1 or None, got {self.multi_step_horizon}")
        self._require_positive_seconds("episode_s")
        if self.seed < 0:
            raise ValueError(f"DemoConfig.seed must be >= 0, got {self.seed}")

    @classmethod
    def quick(cls, **overrides: Any) -> DemoConfig:
        """A seconds-long version for smoke tests."""
        sizes = dict(
            sac_timesteps=600,
            n_snapshots=2,
            episodes_per_snapshot=2,
            model_updates=30,
            multi_step_horizon=2,
            n_members=2,
            episode_s=0.3,
        )
        return cls(**{**sizes, **overrides})


def run_demo(config: DemoConfig, out_dir: str | Path = "runs/demo", progress: bool = True) -> dict[str, Any]:
    """Run (or resume) the demo into ``out_dir`` and return its summary; prints the table."""
    from mbrl_gym.planning.config import TRUE_MODEL, planner_preset

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_json(out / "demo_config.json", config.to_dict())
    timings: dict[str, float] = {}
    planner = planner_preset(config.task)

    started = time.perf_counter()
    print(f"[1/4] collecting a {config.n_snapshots}-snapshot SAC dataset ({config.sac_timesteps} training steps)")
    collected = _collect(config, planner, out / "data", progress)
    timings["collect_s"] = time.perf_counter() - started

    started = time.perf_counter()
    print(f"[2/4] training a {config.n_members}-member deterministic ensemble ({config.model_updates} updates)")
    fit = _train(config, out / "data", out / "model", progress)
    timings["train_s"] = time.perf_counter() - started
    # train_from_dataset wrote the open-loop check on held-out episodes next to the model.
    shutil.copyfile(out / "model" / "open_loop.png", out / "open_loop.png")

    results = {}
    for step, (label, model) in enumerate((("learned", str(out / "model")), ("true", TRUE_MODEL)), start=3):
        started = time.perf_counter()
        print(f"[{step}/4] planning with the {label} model")
        results[label] = _evaluate(config, planner, model, out / f"evaluate-{label}", progress)
        timings[f"evaluate_{label}_s"] = time.perf_counter() - started

    best = fit.best
    summary = {
        "task": config.task,
        "dataset_snapshot_scores": [s["task_score"]["mean"] for s in collected.summary],
        "model_trajectory_mse": best["trajectory_mse"],
        "model_trajectory_s": best["trajectory_steps"] * fit.model.dt,
        "model_best_update": fit.best_update,
        "learned": results["learned"],
        "true": results["true"],
        "ratio_learned_to_true": results["learned"]["task_score"]["mean"] / results["true"]["task_score"]["mean"],
        "timings_s": timings,
        # The scores are bit-for-bit those of another run only on the same versions, CPU kind and threads.
        "versions": library_versions(),
        "machine": machine_record(),
    }
    atomic_write_json(out / "summary.json", summary)
    _plot_scores(summary, out / "scores.png")
    print(format_table(summary, config))
    print(f"results, plots and TensorBoard logs in {out}  (tensorboard --logdir {out})")
    return summary


def _collect(config: DemoConfig, planner: PlannerConfig, out: Path, progress: bool) -> CollectResult:
    """Stage 1: the multi-snapshot SAC dataset, at the planner's replan interval."""
    from mbrl_gym.data import CollectConfig, collect

    collect_config = CollectConfig(
        task=config.task,
        total_timesteps=config.sac_timesteps,
        n_snapshots=config.n_snapshots,
        episodes_per_snapshot=config.episodes_per_snapshot,
        seed=config.seed,
        control_dt=planner.replan_interval_s,
        time_limit_s=config.episode_s,
        hyperparams={"learning_starts": min(1000, config.sac_timesteps // 4)},
    )
    return collect(collect_config, out, progress=progress, log=None)


def _train(config: DemoConfig, dataset: Path, out: Path, progress: bool) -> FitResult:
    """Stage 2: the deterministic ensemble with the multi-step loss."""
    from mbrl_gym.models.fit import train_from_dataset

    training: dict[str, Any] = {"n_updates": config.model_updates, "eval_every": max(1, config.model_updates // 6)}
    if config.multi_step_horizon is not None:
        training["multi_step_horizon"] = config.multi_step_horizon
    return train_from_dataset(
        str(dataset),
        "deterministic",
        out,
        model_overrides={"n_members": config.n_members},
        training_overrides={**training, "seed": config.seed},
        progress=progress,
    )


def _evaluate(config: DemoConfig, planner: PlannerConfig, model: str, out: Path, progress: bool) -> dict[str, Any]:
    """Stages 3 and 4: planned episodes with ``model`` (a model folder or ``TRUE_MODEL``)."""
    from mbrl_gym.evaluation.runner import EvaluationConfig, evaluate

    evaluation = EvaluationConfig(
        task=config.task,
        model=model,
        episodes=config.eval_episodes,
        seed=config.seed,
        time_limit_s=config.episode_s,
    )
    return evaluate(evaluation, planner, out, progress=progress)


def format_table(summary: dict[str, Any], config: DemoConfig) -> str:
    length = f"{config.episode_s:g} s" if config.episode_s else "full-length"
    learned, true = summary["learned"], summary["true"]
    rows = [
        f"{summary['task']}, {length} episodes, normalised score (dm_control reward, max 1000):",
        *(
            f"  dataset snapshot {i}        {score:7.1f}   (SAC policy)"
            for i, score in enumerate(summary["dataset_snapshot_scores"])
        ),
        f"  CEM-MPC, learned model    {learned['task_score']['mean']:7.1f}   "
        f"({1000 * learned['replan_time_s_median']:.0f} ms per replan; {summary['model_trajectory_s']:g} s "
        f"trajectory MSE {summary['model_trajectory_mse']:.4f})",
        f"  CEM-MPC, true model       {true['task_score']['mean']:7.1f}   "
        f"({1000 * true['replan_time_s_median']:.0f} ms per replan)",
        f"  learned / true            {summary['ratio_learned_to_true']:7.2f}",
    ]
    return "\n".join(rows)


def _plot_scores(summary: dict[str, Any], path: Path) -> None:
    plt = pyplot()

    names = [f"snapshot {i}" for i in range(len(summary["dataset_snapshot_scores"]))] + ["MPC learned", "MPC true"]
    values = [*summary["dataset_snapshot_scores"], summary["learned"]["task_score"]["mean"]]
    values.append(summary["true"]["task_score"]["mean"])
    colors = ["0.6"] * len(summary["dataset_snapshot_scores"]) + ["tab:blue", "tab:green"]
    fig, ax = plt.subplots(figsize=(6, 3.2))
    ax.bar(np.arange(len(values)), values, color=colors)
    ax.set_xticks(np.arange(len(values)), names, rotation=20)
    ax.set_ylabel("normalised score")
    ax.set_ylim(0, 1000)
    ax.set_title(f"{summary['task']}: dataset policies vs planning")
    fig.tight_layout()
    save_figure(fig, path)
