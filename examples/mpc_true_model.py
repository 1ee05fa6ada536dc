"""CEM-MPC with the true model as a drop-in policy: a plain Gymnasium loop, then SB3's evaluate_policy.

.venv/bin/python examples/mpc_true_model.py                          # Table 1 planner, a 2 s episode
.venv/bin/python examples/mpc_true_model.py --task walker-walk --seconds 1 --particles 100
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor

import mbrl_gym  # noqa: F401  (registers mbrl_gym/<domain>-<task>-v0)
from mbrl_gym.planning import planner_preset, true_model_policy


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="cartpole-swingup")
    parser.add_argument("--seconds", type=float, default=2.0, help="episode length in s")
    parser.add_argument("--particles", type=int, help="CEM particles (default: Table 1)")
    parser.add_argument("--episodes", type=int, default=1, help="episodes for evaluate_policy")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)

    # The paper's Table 1 planner for the task; any field can be overridden.
    overrides = {"n_particles": args.particles} if args.particles else {}
    config = planner_preset(args.task, **overrides)
    # The paper steps its environments at the replan interval (0.01 s on most tasks).
    env = gym.make(f"mbrl_gym/{args.task}-v0", control_timestep=config.replan_interval_s, time_limit_s=args.seconds)

    # 1. A plain Gymnasium loop. The policy plans with a copy of env's own simulator, so it must be
    #    built from the env it will act in; predict() has SB3's signature and returns (action, state).
    policy = true_model_policy(env, config, seed=args.seed)
    obs, info = env.reset(seed=args.seed)
    done = False
    while not done:
        action, _ = policy.predict(obs)
        obs, reward, terminated, truncated, info = env.step(action)
        done = terminated or truncated
    replans = [d.planning_time_s for d in policy.diagnostics() if d.replanned]
    print(
        f"{args.task}, {args.seconds:g} s: normalised score {info['task_score']:.1f} (dm_control's reward), "
        f"{1000 * np.median(replans):.0f} ms per replan"
    )

    # 2. The same policy type through SB3's evaluate_policy, which only needs predict(). A Monitor
    #    makes SB3 report the true episode returns.
    eval_env = Monitor(
        gym.make(f"mbrl_gym/{args.task}-v0", control_timestep=config.replan_interval_s, time_limit_s=args.seconds)
    )
    eval_policy = true_model_policy(eval_env, config, seed=args.seed)
    mean_return, std_return = evaluate_policy(eval_policy, eval_env, n_eval_episodes=args.episodes)
    print(f"evaluate_policy over {args.episodes} episode(s): return {mean_return:.2f} +- {std_return:.2f}")
    return {"score": info["task_score"], "mean_return": mean_return}


if __name__ == "__main__":
    main()
