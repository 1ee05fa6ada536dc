"""Soak: an MPC policy in a plain Gymnasium loop for many steps keeps its memory flat.

The loop resets the environment when an episode ends but never tells the policy (no ``episode_start``), as
a hand-written loop does. Resident memory is read at ``--checkpoint`` steps and at the end; the bar is the
end within 2% of the checkpoint. Both planners use cheap settings: the point is memory, not scores.

Run:  .venv/bin/python benchmarks/soak_benchmark.py [--steps 200000] [--checkpoint 20000]
          [--models true learned] [--json out.json]
"""

from __future__ import annotations

import argparse
import gc
import os
import time

import gymnasium as gym
import numpy as np
import torch
from tqdm.auto import tqdm

import mbrl_gym  # noqa: F401
from mbrl_gym.envs import get_task_spec
from mbrl_gym.models import DynamicsEnsemble, ModelConfig
from mbrl_gym.planning import LearnedDynamics, MPCPolicy, planner_preset, true_model_policy

TASK = "cartpole-swingup"
CHEAP = planner_preset(TASK, n_particles=8, horizon_s=0.1, point_dt=0.05, replan_interval_s=None, dynamics_dt=None)


def resident_mb() -> float:
    """This process's resident memory now (not the peak), in MiB."""
    with open("/proc/self/statm") as handle:
        pages = int(handle.read().split()[1])
    return pages * os.sysconf("SC_PAGE_SIZE") / 2**20


def learned_policy(seed: int) -> MPCPolicy:
    spec = get_task_spec(TASK)
    torch.manual_seed(seed)
    model = DynamicsEnsemble(ModelConfig(hidden_sizes=(64, 64), n_members=5, dt=0.05), spec.obs_dim, spec.action_dim)
    obs = torch.randn(1000, spec.obs_dim)
    model.fit_statistics(obs, torch.rand(1000, spec.action_dim) * 2 - 1, obs + 0.05 * torch.randn(1000, spec.obs_dim))
    dynamics = LearnedDynamics(model.eval(), spec.reward, spec.action_low, spec.action_high)
    return MPCPolicy(dynamics, CHEAP, control_dt=0.05, seed=seed)


def soak(kind: str, steps: int, checkpoint: int, seed: int = 0, progress: bool = True) -> dict:
    env = gym.make(f"mbrl_gym/{TASK}-v0", control_timestep=0.05)
    policy = true_model_policy(env, CHEAP, seed=seed, n_threads=1) if kind == "true" else learned_policy(seed)
    obs, _ = env.reset(seed=seed)
    at_checkpoint = None
    started = time.perf_counter()
    for step in tqdm(range(1, steps + 1), desc=f"soak ({kind} model)", disable=not progress, mininterval=5):
        action, _ = policy.predict(obs)
        obs, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            obs, _ = env.reset()
        if step == checkpoint:
            gc.collect()
            at_checkpoint = resident_mb()
    gc.collect()
    at_end = resident_mb()
    return {
        "model": kind,
        "steps": steps,
        "checkpoint_steps": checkpoint,
        "rss_mb_at_checkpoint": at_checkpoint,
        "rss_mb_at_end": at_end,
        "growth": at_end / at_checkpoint - 1.0,
        "diagnostics_kept": len(policy.diagnostics()),
        "steps_per_s": steps / (time.perf_counter() - started),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=200_000)
    parser.add_argument("--checkpoint", type=int, default=20_000)
    parser.add_argument("--models", nargs="+", choices=["true", "learned"], default=["true", "learned"])
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--json")
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args()
    if not 0 < args.checkpoint < args.steps:
        parser.error("--checkpoint must lie between 0 and --steps")
    torch.set_num_threads(args.threads)
    rows = []
    for kind in args.models:
        row = soak(kind, args.steps, args.checkpoint, progress=not args.no_progress)
        rows.append(row)
        verdict = "within" if abs(row["growth"]) <= 0.02 else "NOT within"
        print(
            f"{kind:7s} model: {row['steps']} steps, resident {row['rss_mb_at_checkpoint']:.1f} MiB at "
            f"{row['checkpoint_steps']} -> {row['rss_mb_at_end']:.1f} MiB at the end ({100 * row['growth']:+.2f}%, "
            f"{verdict} 2%); diagnostics kept {row['diagnostics_kept']}; {row['steps_per_s']:.0f} steps/s",
            flush=True,
        )
    if args.json:
        from mbrl_gym.common.io import atomic_write_json

        atomic_write_json(args.json, {"rows": rows, "bar": 0.02})
    if any(abs(r["growth"]) > 0.02 for r in rows):
        raise SystemExit(1)


if __name__ == "__main__":
    np.seterr(all="ignore")
    main()
