"""The whole pipeline on a small default: offline data -> model -> MPC, then the model-based loop.

``mbrl-gym demo`` (and ``make demo``) runs ``run_demo``: collect a small multi-snapshot SAC dataset on
cartpole-swingup, plan with the true model for reference, then start an ``MPCAgent`` from the dataset: its
first model (the offline pipeline's, trained on the SAC data alone) plans one episode, and every round after
retrains it on its own MPC episodes, until the learned model's score reaches ``target_ratio`` of the true
model's or ``max_rounds`` pass. Every stage writes into its own folder under ``out_dir`` and resumes there,
so a second run only prints the table.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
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
    from mbrl_gym.agents import MPCAgent
    from mbrl_gym.data import CollectResult
    from mbrl_gym.planning.config import PlannerConfig


@dataclass(frozen=True)
class DemoConfig(JsonConfig):
    """Sizes of the demo's stages (defaults: about 9 minutes on 2 idle CPU cores with all 6 rounds, docs/results.md).

    Attributes:
        task: the task.
        sac_timesteps: SAC training steps of the data-collecting agent.
        n_snapshots: agent snapshots rolled out into the dataset (the first acts almost at random).
        episodes_per_snapshot: recorded episodes per snapshot.
        model_updates: gradient updates of each training (the first on the dataset, then one per round).
        warm_start: each round's training continues from the previous round's weights (``AgentConfig.warm_start``)
            instead of training a fresh ensemble.
        multi_step_horizon: H of the multi-step loss (None: the agent's default, Table 1's capped at 5).
        n_members: ensemble members.
        n_particles: the planner's particles (Table 1's other settings); fewer than Table 1's 200 keep
            each 10 s episode near a minute on 2 cores, for the learned and the true model alike.
        max_rounds: most MPC episodes in the loop (the first plans with the offline model).
        target_ratio: the loop stops once an episode scores this share of the true model's score.
        episode_s: length of the planned episodes, seconds (None: dm_control's).
        step_s: the control, replan and model time step, seconds (None: Table 1's, 0.01 s on
            cartpole-swingup). 0.02 s halves both the replans per episode and the model steps per
            planning horizon, so a planned episode costs a quarter; the dataset is recorded at this step.
        seed: seeds every stage.
    """

    task: str = "cartpole-swingup"
    sac_timesteps: int = 6000
    n_snapshots: int = 3
    episodes_per_snapshot: int = 4
    model_updates: int = 1000
    warm_start: bool = True
    multi_step_horizon: int | None = None
    n_members: int = 5
    n_particles: int = 100
    max_rounds: int = 6
    target_ratio: float = 0.9
    episode_s: float | None = None
    step_s: float | None = 0.02
    seed: int = 0

    def _validate(self) -> None:
        parse_task_name(self.task)  # ValueError naming an unknown task
        for name in (
            "sac_timesteps",
            "n_snapshots",
            "episodes_per_snapshot",
            "model_updates",
            "n_members",
            "max_rounds",
        ):
            if getattr(self, name) < 1:
                raise ValueError(f"DemoConfig.{name} must be >= 1, got {getattr(self, name)}")
        if self.n_particles < 2:
            raise ValueError(f"DemoConfig.n_particles must be >= 2, got {self.n_particles}")
        if self.multi_step_horizon is not None and self.multi_step_horizon < 1:
            raise ValueError(f"DemoConfig.multi_step_horizon must be >= 1 or None, got {self.multi_step_horizon}")
        if not 0 < self.target_ratio <= 1.5:
            raise ValueError(f"DemoConfig.target_ratio must be in (0, 1.5], got {self.target_ratio}")
        self._require_positive_seconds("episode_s", "step_s")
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
            n_particles=16,
            max_rounds=2,
            episode_s=0.3,
        )
        return cls(**{**sizes, **overrides})


def run_demo(config: DemoConfig, out_dir: str | Path = "runs/demo", progress: bool = True) -> dict[str, Any]:
    """Run (or resume) the demo into ``out_dir`` and return its summary; prints the table."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_json(out / "demo_config.json", config.to_dict())
    timings: dict[str, float] = {}
    planner = demo_planner(config)

    # The true model's reference episode does not need the dataset: where the cores allow, it plans in a second
    # process while this one collects (what that saves depends on how much the two slow each other: results.md).
    started = time.perf_counter()
    true_stage = _TrueModelStage(config, planner, out / "evaluate-true", progress)
    beside = (
        " (the true model plans its reference episode beside it, in a second process)" if true_stage.parallel else ""
    )
    print(
        f"[1/3] collecting a {config.n_snapshots}-snapshot SAC dataset ({config.sac_timesteps} training steps){beside}"
    )
    try:
        collected = _collect(config, planner, out / "data", progress)
        timings["collect_s"] = time.perf_counter() - started
        print("[2/3] planning with the true model" + (": waiting for it" if true_stage.parallel else ""))
        true, timings["evaluate_true_s"] = true_stage.result()
    finally:
        true_stage.close()
    timings["collect_and_true_wall_s"] = time.perf_counter() - started
    target = config.target_ratio * true["task_score"]["mean"]

    started = time.perf_counter()
    print(
        f"[3/3] a model-based agent from the dataset: its offline model plans one episode, then each round "
        f"retrains on its own episodes, until {target:.1f} ({config.target_ratio:g}x the true model) or "
        f"{config.max_rounds} episodes"
    )
    agent = _loop(config, planner, out, target, progress)
    timings["loop_s"] = time.perf_counter() - started

    rounds = _round_rows(agent)
    summary = {
        "task": config.task,
        "dataset_snapshot_scores": [s["task_score"]["mean"] for s in collected.summary],
        "true": true,
        "rounds": rounds,
        "offline_score": rounds[0]["task_score"],
        "final_score": rounds[-1]["task_score"],
        "ratio_offline_to_true": rounds[0]["task_score"] / true["task_score"]["mean"],
        "ratio_learned_to_true": rounds[-1]["task_score"] / true["task_score"]["mean"],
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


def default_demo_threads() -> int:
    """The demo's threads where none are given: ``OMP_NUM_THREADS`` where set, else 2 where the process may use
    2 or more cores. The demo is meant to run alone, and alone 2 threads are faster than 1 at every stage; the
    thread policy's half the cores (``common.threads``) is for jobs side by side. More than 2 is not measured."""
    from mbrl_gym.common.threads import available_cores, configured_threads

    return configured_threads() or min(2, available_cores())


def demo_planner(config: DemoConfig) -> PlannerConfig:
    """Table 1's planner of the task at the demo's particles and time step."""
    from mbrl_gym.planning.config import planner_preset

    steps = {} if config.step_s is None else {"replan_interval_s": config.step_s, "dynamics_dt": config.step_s}
    return planner_preset(config.task, n_particles=config.n_particles, **steps)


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


def _evaluate(config: DemoConfig, planner: PlannerConfig, model: str, out: Path, progress: bool) -> dict[str, Any]:
    """Stage 2: planned episodes with ``model`` (``TRUE_MODEL`` here)."""
    from mbrl_gym.evaluation.runner import EvaluationConfig, evaluate

    evaluation = EvaluationConfig(
        task=config.task, model=model, episodes=1, seed=config.seed, time_limit_s=config.episode_s
    )
    return evaluate(evaluation, planner, out, progress=progress)


class _TrueModelStage:
    """Stage 2, the true model's reference episode: started at once in a child Python process where this
    process's threads fit twice into the cores it may use, else run in this process when its result is asked
    for. The child is a fresh interpreter (``python -c``), not a multiprocessing worker, so a user's script
    that calls ``run_demo`` needs no ``if __name__ == "__main__"`` guard. ``close`` stops a child still
    running (the demo failed or was interrupted while collecting); its folder resumes on the next run."""

    def __init__(self, config: DemoConfig, planner: PlannerConfig, out: Path, progress: bool):
        import torch

        from mbrl_gym.common.threads import available_cores

        self.config, self.planner, self.out, self.progress = config, planner, out, progress
        threads = torch.get_num_threads()
        self.parallel = available_cores() >= 2 * threads
        self.child: subprocess.Popen[str] | None = None
        if self.parallel:
            code = "import sys; from mbrl_gym.demo import _true_model_child; _true_model_child(*sys.argv[1:])"
            # Its output goes to a file, not a pipe: a pipe nobody reads while this process collects could fill
            # and stall the child.
            self.output = tempfile.TemporaryFile(mode="w+")
            self.child = subprocess.Popen(
                [sys.executable, "-c", code, config.to_json(), str(out), str(threads)],
                stdout=self.output,
                stderr=subprocess.STDOUT,
                text=True,
                env={**os.environ, "OMP_NUM_THREADS": str(threads)},
            )

    def result(self) -> tuple[dict[str, Any], float]:
        """The evaluation's summary and the seconds it took (its own time, not the wait for it)."""
        if self.child is None:
            return _timed_true_model_episode(self.config, self.planner, self.out, self.progress)
        code, self.child = self.child.wait(), None
        self.output.seek(0)
        output = self.output.read()
        self.output.close()
        if code != 0:
            raise RuntimeError(f"the true-model stage failed in its own process (exit code {code}):\n{output[-3000:]}")
        # The child's last line of its own; anything printed at its exit (warnings) may follow it.
        timing = next(line for line in reversed(output.splitlines()) if line.startswith('{"seconds"'))
        seconds = float(json.loads(timing)["seconds"])
        # Its episodes are in the folder now: this reads them back (and checks they are this config's).
        return _timed_true_model_episode(self.config, self.planner, self.out, False)[0], seconds

    def close(self) -> None:
        if self.child is not None:
            self.child.kill()
            self.child.wait()
            self.output.close()
            self.child = None


def _true_model_child(config_json: str, out: str, threads: str) -> None:
    """The child process of ``_TrueModelStage``: plans the episode, prints its time as JSON."""
    from mbrl_gym.common.threads import configure_threads

    configure_threads(int(threads))
    config = DemoConfig.from_dict(json.loads(config_json))
    seconds = _timed_true_model_episode(config, demo_planner(config), Path(out), False)[1]
    print(json.dumps({"seconds": seconds}))


def _timed_true_model_episode(
    config: DemoConfig, planner: PlannerConfig, out: Path, progress: bool
) -> tuple[dict[str, Any], float]:
    from mbrl_gym.planning.config import TRUE_MODEL

    started = time.perf_counter()
    summary = _evaluate(config, planner, TRUE_MODEL, out, progress)
    return summary, time.perf_counter() - started


def _loop(config: DemoConfig, planner: PlannerConfig, out: Path, target: float, progress: bool) -> MPCAgent:
    """Stage 3: the agent, one MPC episode per round, until an episode reaches ``target`` or the rounds end."""
    from mbrl_gym.agents import AgentConfig, MPCAgent

    agent_config = AgentConfig(
        task=config.task,
        updates_per_round=config.model_updates,
        warm_start=config.warm_start,
        planner=planner,
        time_limit_s=config.episode_s,
        seed=config.seed,
    )
    if config.step_s is not None:
        agent_config = agent_config.with_time_step(config.step_s)
    if config.multi_step_horizon is not None or config.n_members != 5:
        resolved = agent_config.resolved()
        assert resolved.training is not None and resolved.model is not None
        horizon = config.multi_step_horizon or resolved.training.multi_step_horizon
        agent_config = agent_config.replace(
            model=resolved.model.replace(n_members=config.n_members),
            training=resolved.training.replace(multi_step_horizon=horizon),
        )
    agent = MPCAgent(
        config.task, agent_config, out_dir=out / "agent", init_dataset=out / "data", verbose=0, progress=progress
    )

    def last_episode(local_vars: dict[str, Any], global_vars: dict[str, Any]) -> bool:
        """Stops the agent at the end of the episode that ends the loop, so that no model is trained after it."""
        if not local_vars["dones"][0]:
            return True
        acted = len(agent.own_episodes()) + 1
        return local_vars["infos"][0]["task_score"] < target and acted < config.max_rounds

    while True:
        acted = agent.own_episodes()
        if acted:
            score = acted[-1].metadata["task_score"]
            print(
                f"  episode {len(acted)}: {score:7.1f}  (model trained on the dataset + {len(acted) - 1} own episodes)"
            )
        if (acted and acted[-1].metadata["task_score"] >= target) or len(acted) >= config.max_rounds:
            return agent
        # One more round: an episode with the current model, then (unless it ends the loop) retrain.
        agent.learn(agent.num_timesteps + 1, callback=last_episode)


def _round_rows(agent: MPCAgent) -> list[dict[str, Any]]:
    """Per MPC episode of the loop: its score, replan time and the model it planned with."""
    rows = []
    for index, episode in enumerate(agent.own_episodes()):
        model_round = episode.metadata["round"] - 1
        rows.append(
            {
                "episode": index + 1,
                "task_score": episode.metadata["task_score"],
                "replan_time_s": episode.metadata.get("replan_time_s"),
                "model_trajectory_mse": agent.rounds[model_round]["model_trajectory_mse"],
                "own_episodes_trained_on": index,
            }
        )
    return rows


def format_table(summary: dict[str, Any], config: DemoConfig) -> str:
    length = f"{config.episode_s:g} s" if config.episode_s else "full-length"
    true = summary["true"]
    rows = [
        f"{summary['task']}, {length} episodes, normalised score (dm_control reward, max 1000):",
        *(
            f"  dataset snapshot {i}              {score:7.1f}   (SAC policy)"
            for i, score in enumerate(summary["dataset_snapshot_scores"])
        ),
        f"  CEM-MPC, true model             {true['task_score']['mean']:7.1f}   "
        f"({1000 * true['replan_time_s_median']:.0f} ms per replan)",
    ]
    for row in summary["rounds"]:
        own = row["own_episodes_trained_on"]
        label = "offline model (dataset only)" if own == 0 else f"loop, + {own} own episode{'s' if own > 1 else ''}"
        rows.append(
            f"  CEM-MPC, {label:<22} {row['task_score']:7.1f}   ({1000 * (row['replan_time_s'] or 0):.0f} ms per "
            f"replan; 0.5 s trajectory MSE {row['model_trajectory_mse']:.4f})"
        )
    rows.append(
        f"  learned / true: offline {summary['ratio_offline_to_true']:.2f}, after the loop "
        f"{summary['ratio_learned_to_true']:.2f}"
    )
    return "\n".join(rows)


def _plot_scores(summary: dict[str, Any], path: Path) -> None:
    plt = pyplot()

    snapshots = summary["dataset_snapshot_scores"]
    names = [f"snapshot {i}" for i in range(len(snapshots))] + [f"MPC ep {r['episode']}" for r in summary["rounds"]]
    values = [*snapshots, *(r["task_score"] for r in summary["rounds"])]
    colors = ["0.6"] * len(snapshots) + ["tab:blue"] * len(summary["rounds"])
    fig, ax = plt.subplots(figsize=(7, 3.4))
    ax.bar(np.arange(len(values)), values, color=colors)
    ax.axhline(summary["true"]["task_score"]["mean"], color="tab:green", label="MPC, true model")
    ax.set_xticks(np.arange(len(values)), names, rotation=30)
    ax.set_ylabel("normalised score")
    ax.set_ylim(0, 1000)
    ax.set_title(f"{summary['task']}: dataset policies, then the learned-model MPC in the loop")
    ax.legend(loc="upper left")
    fig.tight_layout()
    save_figure(fig, path)
