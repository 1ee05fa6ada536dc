"""Train a dynamics ensemble on a multi-snapshot dataset, then plan with it (and with the true model).

.venv/bin/python examples/train_and_plan.py --dataset runs/collect/cartpole-swingup-sac-seed0 --updates 5000
.venv/bin/python examples/train_and_plan.py     # collects a small dataset first (a few minutes)
"""

from __future__ import annotations

import argparse
from pathlib import Path

import gymnasium as gym

import mbrl_gym  # noqa: F401  (registers the environments)
from mbrl_gym.data import CollectConfig, collect
from mbrl_gym.evaluation import run_episode
from mbrl_gym.models.fit import train_from_dataset
from mbrl_gym.planning import LearnedDynamics, MPCPolicy, planner_preset, true_model_policy


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dataset", help="a collect output folder or Minari id (default: collect a small one)")
    parser.add_argument("--task", default="cartpole-swingup", help="task of the collected dataset")
    parser.add_argument("--timesteps", type=int, default=5_000, help="SAC steps when collecting")
    parser.add_argument("--episodes", type=int, default=4, help="episodes per snapshot when collecting (>= 2)")
    parser.add_argument("--kind", choices=["deterministic", "stochastic"], default="deterministic")
    parser.add_argument("--updates", type=int, default=2_000, help="gradient updates")
    parser.add_argument("--horizon", type=int, help="multi-step loss horizon (default: Table 1)")
    parser.add_argument("--particles", type=int, help="CEM particles (default: Table 1)")
    parser.add_argument("--seconds", type=float, default=2.0, help="evaluation episode length in s")
    parser.add_argument("--out", default="runs/examples/train-and-plan")
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)
    out = Path(args.out)
    progress = not args.no_progress

    # 1. The dataset: snapshots of a SAC agent during training (see examples/collect_dataset.py).
    dataset = args.dataset
    if dataset is None:
        config = CollectConfig(
            task=args.task,
            total_timesteps=args.timesteps,
            n_snapshots=3,
            episodes_per_snapshot=args.episodes,
            time_limit_s=args.seconds,
            hyperparams={"learning_starts": min(500, args.timesteps // 2)},
        )
        dataset = collect(config, out / "data", progress=progress).out_dir

    # 2. The model: the task's Table 1 ensemble, fitted on the dataset's stored training episodes and
    #    validated on its held-out ones; the best version is saved as <out>/model/model.pt.
    training = {"n_updates": args.updates, "eval_every": max(1, args.updates // 4)}
    if args.horizon:
        training["multi_step_horizon"] = args.horizon
    fit = train_from_dataset(
        dataset, kind=args.kind, out_dir=out / "model", training_overrides=training, progress=progress
    )
    best = next(h for h in fit.history if h["update"] == fit.best_update)
    print(f"best model at update {fit.best_update}: test trajectory MSE {best['trajectory_mse']:.3g} (normalised)")

    # 3. Planning with it: LearnedDynamics loads the checkpoint with its task's reward and action bounds,
    #    MPCPolicy plans through it exactly as through the simulator.
    dynamics = LearnedDynamics.from_checkpoint(out / "model")
    overrides = {"n_particles": args.particles} if args.particles else {}
    planner = planner_preset(dynamics.task, **overrides)
    env = gym.make(
        f"mbrl_gym/{dynamics.task}-v0", control_timestep=planner.replan_interval_s, time_limit_s=args.seconds
    )
    learned = run_episode(env, MPCPolicy(dynamics, planner, control_dt=planner.replan_interval_s), seed=0)
    # 4. The same planner with the true model: the score a perfect model would reach.
    true = run_episode(env, true_model_policy(env, planner), seed=0)
    print(f"{dynamics.task}, {args.seconds:g} s episode, normalised score (dm_control's reward):")
    print(
        f"  learned model {learned.task_score:7.1f}   reward discrepancy per step "
        f"{sum(learned.reward_discrepancy) / max(1, len(learned.reward_discrepancy)):+.4f}"
    )
    print(f"  true model    {true.task_score:7.1f}")
    return {"learned": learned.task_score, "true": true.task_score, "model": str(out / "model" / "model.pt")}


if __name__ == "__main__":
    main()
