"""Distil learned-model MPC on cartpole-swingup into a TD3 actor, then score both and time their predict.

OMP_NUM_THREADS=1 .venv/bin/python examples/distill_cartpole.py --model runs/dev/cartpole-det-H5 --out runs/dev/distill
.venv/bin/python examples/distill_cartpole.py --model M --iterations 1 --episodes 1 --seconds 1 --particles 20  # smoke

The teacher is ``learned_model_policy(--model)`` with the Table 1 planner at the paper's 0.01 s step; each of
its steps is a replan (~0.15 s on one core), so a 10 s episode costs ~2.5 min. Distillation (resumable in
``--out``/distill) labels ``--bc-episodes`` teacher episodes, then ``--iterations`` x ``--episodes`` DAgger
episodes of ``--collect-seconds``, fitting ``--candidates`` students per iteration, and keeps the best-scoring
student; then the saved student (a
fresh ``TD3.load``) and a fresh teacher play ``--eval-episodes`` episodes from the same reset seeds.
``--out``/results.json (also printed) holds both scores, their ratio, and the median wall time of one
``predict`` of each: per step of those episodes, and on the same observations.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3 import TD3

import mbrl_gym  # noqa: F401  (registers the environments)
from mbrl_gym.agents.distill import DistillConfig, distill, time_predict
from mbrl_gym.common.io import atomic_write_json
from mbrl_gym.planning import learned_model_policy, planner_preset

EVAL_SEED = 5_000  # the evaluation episodes' reset seeds: EVAL_SEED, EVAL_SEED + 1, ... (no collection uses them)


def play(policy: Any, env: gym.Env, seed: int) -> dict[str, Any]:
    """One episode from ``reset(seed)``: its score and the wall time of each ``predict`` call."""
    obs, _ = env.reset(seed=seed)
    start, done, times, info = np.ones(1, dtype=bool), False, [], {}
    observations = []
    while not done:
        observations.append(obs)
        began = time.perf_counter()
        action, _ = policy.predict(obs, episode_start=start, deterministic=True)
        times.append(time.perf_counter() - began)
        start[:] = False
        obs, _, terminated, truncated, info = env.step(action)
        done = terminated or truncated
    return {
        "seed": seed,
        "score": float(info["score"]),
        "task_score": float(info["task_score"]),
        "steps": len(times),
        "predict_s_median": float(np.median(times[1:] if len(times) > 1 else times)),
        "observations": np.stack(observations),
    }


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", required=True, help="a trained cartpole-swingup model (model.pt or its folder)")
    parser.add_argument("--iterations", type=int, default=2, help="DAgger iterations after the BC fit")
    parser.add_argument("--episodes", type=int, default=1, help="episodes labelled per DAgger iteration")
    parser.add_argument("--bc-episodes", type=int, default=2, help="teacher episodes for the first (BC) fit")
    parser.add_argument("--collect-seconds", type=float, default=4.0, help="length of each DAgger episode in s")
    parser.add_argument("--candidates", type=int, default=4, help="students fitted per iteration, the best kept")
    parser.add_argument("--epochs", type=int, default=200, help="passes over the data per fit")
    parser.add_argument(
        "--teacher-noise", type=float, default=0.0, help="noise on the teacher's executed actions (DART), half ranges"
    )
    parser.add_argument(
        "--clean-bc-episodes", type=int, default=0, help="the first BC episodes without --teacher-noise (default 0)"
    )
    parser.add_argument("--eval-episodes", type=int, default=3, help="episodes of the student and of the teacher")
    parser.add_argument("--seconds", type=float, default=10.0, help="episode length in s (the task's is 10)")
    parser.add_argument("--particles", type=int, help="CEM particles (default: Table 1's 200)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="runs/examples/distill-cartpole")
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)
    out = Path(args.out)
    overrides = {"n_particles": args.particles} if args.particles else {}
    planner = planner_preset("cartpole-swingup", **overrides)

    def make_env() -> gym.Env:
        return gym.make("mbrl_gym/cartpole-swingup-v0", control_timestep=0.01, time_limit_s=args.seconds)

    def make_teacher():
        return learned_model_policy(args.model, planner, task="cartpole-swingup", control_dt=0.01, seed=args.seed)

    config = DistillConfig(
        iterations=args.iterations,
        bc_episodes=args.bc_episodes,
        episodes_per_iteration=args.episodes,
        collect_steps=max(1, round(args.collect_seconds / 0.01)),
        candidates=args.candidates,
        epochs=args.epochs,
        teacher_noise=args.teacher_noise,
        clean_bc_episodes=args.clean_bc_episodes,
        seed=args.seed,
    )
    started = time.perf_counter()
    result = distill(make_teacher(), make_env(), config, out_dir=out / "distill", progress=not args.no_progress)
    distill_s = time.perf_counter() - started

    # A fresh load: the student as a user gets it, without the planner; a fresh teacher from the same seed.
    student = TD3.load(result.path, device="cpu")
    env = make_env()
    student_runs = [play(student, env, EVAL_SEED + k) for k in range(args.eval_episodes)]
    teacher_runs = [play(make_teacher(), env, EVAL_SEED + k) for k in range(args.eval_episodes)]
    # The helper on the same observations (the first teacher episode's first 100, in order).
    same = time_predict(student, make_teacher(), teacher_runs[0]["observations"][:101]) if teacher_runs else None

    def scores(runs: list[dict[str, Any]]) -> dict[str, Any]:
        values = [r["score"] for r in runs]
        return {
            "mean": float(np.mean(values)) if values else None,
            "episodes": [{k: v for k, v in r.items() if k != "observations"} for r in runs],
        }

    student_scores, teacher_scores = scores(student_runs), scores(teacher_runs)
    ratio = None
    if student_scores["mean"] is not None and teacher_scores["mean"]:
        ratio = student_scores["mean"] / teacher_scores["mean"]
    student_step = float(np.median([r["predict_s_median"] for r in student_runs])) if student_runs else None
    teacher_step = float(np.median([r["predict_s_median"] for r in teacher_runs])) if teacher_runs else None
    report = {
        "model": str(args.model),
        "seconds": args.seconds,
        "planner": planner.to_dict(),
        "distill_config": config.to_dict(),
        "distill_s": distill_s,
        "distill_summary": result.summary,
        "student": student_scores,
        "teacher": teacher_scores,
        "score_ratio": ratio,
        "predict_s_per_step": {
            "student": student_step,
            "teacher": teacher_step,
            "speedup": teacher_step / student_step if student_step and teacher_step else None,
        },
        "predict_same_observations": None if same is None else same.to_dict(),
        "student_path": str(result.path),
    }
    atomic_write_json(out / "results.json", report)
    print(json.dumps({k: v for k, v in report.items() if k not in ("planner", "distill_config")}, indent=2))
    return report


if __name__ == "__main__":
    main()
