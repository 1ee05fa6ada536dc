"""A learned terminal value on cartpole-swingup: a 0.5 s plan with V against the Table 1 1.25 s plan without.

Fits a ``ValueEnsemble`` on a dataset's transitions (TD(lambda) with the task's batched reward at the model
step), then runs MPC on one learned model with the same environment seeds in three ways, interleaved per
seed so that the machine's load falls on all alike: the Table 1 planner (1.25 s horizon, no value), the
0.5 s planner with V (discounted by V's gamma) and the 0.5 s planner alone (what V adds). Writes
``<out>/value.pt`` and ``<out>/summary.json`` (rewritten after every episode).

.venv/bin/python examples/terminal_value_cartpole.py --model runs/dev/cartpole/model.pt \\
    --data runs/collect/cartpole-swingup-sac-repeat8-seed0 --episodes 3 --out runs/examples/terminal-value
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

import mbrl_gym  # noqa: F401  (registers the environments)
from mbrl_gym.agents.value import ValueConfig, fit_value, load_value, planner_config_for, save_value
from mbrl_gym.common.io import atomic_write_json, make_out_dir
from mbrl_gym.common.timesteps import multiple_of
from mbrl_gym.data import load_episodes
from mbrl_gym.envs.task_spec import get_task_spec
from mbrl_gym.evaluation import run_episode
from mbrl_gym.models.data import Trajectories
from mbrl_gym.planning import LearnedDynamics, MPCPolicy, planner_preset

CONDITIONS = ("long", "short_value", "short")


def fit_or_load_value(args: argparse.Namespace, dynamics: LearnedDynamics, out: Path) -> tuple[Any, dict[str, Any]]:
    """The value: loaded from ``--value``, or fitted on ``--data`` at the model's step and saved."""
    if args.value:
        value = load_value(args.value)
        return value, {"loaded": str(args.value), **value.meta.get("fit", {})}
    episodes = load_episodes(args.data)
    if dynamics.task is None or episodes.info.task != dynamics.task:
        raise ValueError(f"--data holds {episodes.info.task} episodes, the model plans {dynamics.task}")
    trajectories = Trajectories.from_episodes(episodes)
    k = multiple_of(dynamics.dt, trajectories.dt)
    if k is None:
        raise ValueError(f"the model's step {dynamics.dt} s is not a multiple of the data's {trajectories.dt} s")
    trajectories = trajectories.subsample(k)
    if args.max_episodes is not None:  # the most recent ones: the best behaviour in a collection
        trajectories = Trajectories(
            trajectories.observations[-args.max_episodes :], trajectories.actions[-args.max_episodes :], trajectories.dt
        )
    config = ValueConfig(
        discount=args.discount,
        td_lambda=args.td_lambda,
        n_updates=args.value_updates,
        target_period=args.target_period,
        pessimism=args.pessimism,
        hidden_sizes=tuple(args.value_hidden),
    )
    started = time.perf_counter()
    fit = fit_value(trajectories, reward=get_task_spec(dynamics.task).reward, config=config)
    seconds = time.perf_counter() - started
    save_value(fit.value, out / "value.pt", meta={"task": dynamics.task, "dataset": str(args.data)})
    print(
        f"value: {trajectories.n_transitions} transitions, {seconds:.0f} s; TD error rms "
        f"{fit.metrics['td_error_rms']:.3g}, V in [{fit.metrics['value_min']:.1f}, {fit.metrics['value_max']:.1f}]",
        flush=True,
    )
    return fit.value, {**fit.metrics, "fit_s": seconds, "config": config.to_dict(), "history": fit.history}


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", required=True, help="a trained model (model.pt or its folder)")
    parser.add_argument("--data", help="a dataset or collection folder to fit the value on")
    parser.add_argument("--value", help="a value saved by an earlier run (value.pt) instead of fitting one")
    parser.add_argument("--episodes", type=int, default=3, help="evaluation episodes per condition")
    parser.add_argument("--first-seed", type=int, default=0, help="environment seed of the first episode")
    parser.add_argument("--seconds", type=float, default=None, help="episode length in s (default: the task's)")
    parser.add_argument("--out", default="runs/examples/terminal-value")
    parser.add_argument("--short", type=float, default=0.5, help="the short horizon, s")
    parser.add_argument("--conditions", nargs="+", choices=CONDITIONS, default=list(CONDITIONS))
    parser.add_argument("--discount", type=float, default=ValueConfig.discount, help="V's gamma per model step")
    parser.add_argument("--td-lambda", type=float, default=ValueConfig.td_lambda)
    parser.add_argument("--pessimism", type=float, default=0.0, help="k of the planner's V = mean - k std")
    parser.add_argument("--value-updates", type=int, default=ValueConfig.n_updates)
    parser.add_argument("--target-period", type=int, default=ValueConfig.target_period)
    parser.add_argument("--value-hidden", type=int, nargs="+", default=list(ValueConfig.hidden_sizes))
    parser.add_argument("--max-episodes", type=int, help="fit V on the last N episodes of --data only")
    parser.add_argument("--particles", type=int, help="CEM particles (default: Table 1)")
    args = parser.parse_args(argv)
    if (args.data is None) == (args.value is None):
        parser.error("give --data to fit the value on, or --value to load one")
    out = make_out_dir(args.out, "--out")

    dynamics = LearnedDynamics.from_checkpoint(args.model)
    task = dynamics.task
    assert task is not None
    value, value_info = fit_or_load_value(args, dynamics, out)
    if args.pessimism:
        value.pessimism = args.pessimism
    overrides = {"n_particles": args.particles} if args.particles else {}
    long = planner_preset(task, **overrides)
    short = long.replace(horizon_s=args.short)
    planners = {
        "long": (long, None),
        "short_value": (planner_config_for(value, short, dynamics.dt), value.terminal_value),
        "short": (short, None),
    }
    # Table 1 replans every control step; a task without a preset runs at the model data's step.
    control_dt = long.replan_interval_s or dynamics.dt / dynamics.action_substeps
    env_kwargs: dict[str, Any] = {"control_timestep": control_dt}
    if args.seconds is not None:
        env_kwargs["time_limit_s"] = args.seconds
    env = gym.make(f"mbrl_gym/{task}-v0", **env_kwargs)

    results: dict[str, list[dict[str, Any]]] = {name: [] for name in args.conditions}
    summary: dict[str, Any] = {
        "task": task,
        "model": str(args.model),
        "threads": torch.get_num_threads(),
        "value": value_info,
        "planners": {name: planners[name][0].to_dict() for name in args.conditions},
    }
    for seed in range(args.first_seed, args.first_seed + args.episodes):
        for name in args.conditions:
            config, terminal_value = planners[name]
            policy = MPCPolicy(dynamics, config, control_dt, terminal_value=terminal_value, seed=seed)
            result = run_episode(env, policy, seed=seed)
            record = {k: v for k, v in result.to_dict().items() if k != "reward_discrepancy"}
            results[name].append(record)
            print(
                f"seed {seed} {name:12s} task score {result.task_score:6.1f}  replan {1000 * result.replan_time_s:5.1f}"
                f" ms (median)  episode {result.wall_s:5.0f} s",
                flush=True,
            )
            summary["conditions"] = {n: _summarise(r) for n, r in results.items() if r}
            atomic_write_json(out / "summary.json", summary)
    for name, stats in summary["conditions"].items():
        print(
            f"{name:12s} task score mean {stats['task_score_mean']:6.1f} over {stats['episodes']} "
            f"(min {stats['task_score_min']:.1f}); median replan {1000 * stats['replan_time_s_median']:.1f} ms"
        )
    return summary


def _summarise(records: list[dict[str, Any]]) -> dict[str, Any]:
    scores = [r["task_score"] for r in records]
    return {
        "episodes": len(records),
        "task_scores": scores,
        "scores": [r["score"] for r in records],
        "task_score_mean": float(np.mean(scores)),
        "task_score_min": float(np.min(scores)),
        "replan_time_s_median": float(np.median([r["replan_time_s"] for r in records])),
        "replan_time_s": [r["replan_time_s"] for r in records],
        "episode_wall_s": [r["wall_s"] for r in records],
    }


if __name__ == "__main__":
    main()
