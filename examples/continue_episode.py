"""Take over an evaluated episode at a moment and plan on from there with another planner.

Replays an ``mbrl-gym evaluate`` episode's actions from its environment seed up to ``--at-s`` (the simulator is
deterministic, so this reaches the state the evaluation was in; the script checks every observation on the way),
then plans for ``--for-s`` seconds with the true model or a trained one and reports dm_control's reward over that
stretch. It tells a state that is a dead end for the task from one that is a dead end only for the planner that
led there: ball_in_cup's learned model leaves the ball lying on the floor, and the simulator's planner, put in
its place, catches; the walker's learned models, put in the true-model planner's place mid-stride, let it fall.
``--out`` keeps the stretch (observations, actions, dm_control's rewards) for a closer look.

    python examples/continue_episode.py --from runs/eval/ball_in_cup-catch-500eps-det-rim --seed 9 --at-s 1 \\
        --for-s 3 --model true --reward-option rim_path=1
"""

from __future__ import annotations

import argparse
import io
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from mbrl_gym.common.io import atomic_write_bytes
from mbrl_gym.envs import make_dmc_env
from mbrl_gym.envs.rewards import parse_reward_option
from mbrl_gym.evaluation.runner import episode_trajectories
from mbrl_gym.planning import learned_model_policy, planner_preset, true_model_policy


def replay_to(folder: Path, seed: int, at_s: float):
    """The environment of ``folder``'s evaluation, replayed on seed ``seed`` to ``at_s`` seconds; and its
    observation there and the task."""
    config = json.loads((folder / "config.json").read_text())
    task = config["evaluation"]["task"]
    episodes = episode_trajectories(folder)
    if seed not in episodes:
        raise ValueError(f"{folder} has no trajectory of environment seed {seed}; it has {sorted(episodes)}")
    episode = episodes[seed]
    env = make_dmc_env(task, **config.get("env_kwargs", {}))
    steps = int(round(at_s / env.control_dt))
    if not 0 <= steps <= len(episode):
        raise ValueError(f"--at-s {at_s} is outside the episode ({len(episode) * env.control_dt:g} s)")
    obs, _ = env.reset(seed=seed)
    for t in range(steps + 1):
        if not np.allclose(obs, episode.observations[t], atol=1e-5):
            raise RuntimeError(f"the replay left the recorded episode at step {t}: not the same environment")
        if t < steps:
            obs, *_ = env.step(episode.actions[t])
    return env, obs, task


def reward_option(text: str) -> tuple[str, float]:
    """``--reward-option``'s type, as ``mbrl-gym evaluate`` takes it."""
    try:
        return parse_reward_option(text)
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from None


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--from", dest="folder", type=Path, required=True, help="an `mbrl-gym evaluate` folder")
    parser.add_argument("--seed", type=int, required=True, help="the environment seed of its episode to take over")
    parser.add_argument("--at-s", type=float, required=True, help="when to take over, in s from the episode's start")
    parser.add_argument("--for-s", type=float, default=3.0, help="how long to plan on from there, in s")
    parser.add_argument("--model", default="true", help="'true' (the simulator) or a trained model.pt / run folder")
    parser.add_argument("--reward-option", type=reward_option, action="append", default=[], metavar="NAME=NUMBER")
    parser.add_argument("--n-particles", type=int, help="override the preset's candidates per replan")
    parser.add_argument("--noise-std", type=float, help="override the preset's exploration noise (x action half-range)")
    parser.add_argument("--uncertainty-penalty", type=float, help="members' mean return - lambda x their spread")
    parser.add_argument("--elite-mean", action="store_true", help="execute the elite mean, not the best plan")
    parser.add_argument("--out", type=Path, help="keep the stretch here (.npz: observations, actions, task_rewards)")
    args = parser.parse_args(argv)

    env, obs, task = replay_to(args.folder, args.seed, args.at_s)
    overrides: dict[str, Any] = {"reward_options": dict(args.reward_option)}
    for name in ("n_particles", "noise_std", "uncertainty_penalty"):
        if getattr(args, name) is not None:
            overrides[name] = getattr(args, name)
    if args.elite_mean:
        overrides["argmax"] = False
    config = planner_preset(task, **overrides)
    if args.model == "true":
        policy = true_model_policy(env, config, seed=args.seed, n_threads=1)
    else:
        policy = learned_model_policy(args.model, config, task=task, control_dt=env.control_dt, seed=args.seed)
    observations, actions, task_rewards = [obs], [], []
    start = time.perf_counter()
    for _ in range(int(round(args.for_s / env.control_dt))):
        action, _ = policy.predict(obs, deterministic=True)
        obs, _, terminated, truncated, info = env.step(action)
        observations.append(obs)
        actions.append(action)
        task_rewards.append(info["task_reward"])
        if terminated or truncated:
            break
    env.close()
    rewards = np.asarray(task_rewards)
    reached = np.flatnonzero(rewards >= 1.0)
    result = {
        "score": float(1000 * rewards.mean()) if rewards.size else 0.0,
        "first_full_reward_s": float((reached[0] + 1) * env.control_dt) if reached.size else None,
        "steps": int(rewards.size),
        "wall_s": time.perf_counter() - start,
    }
    if args.out is not None:
        buffer = io.BytesIO()
        np.savez(buffer, observations=np.asarray(observations), actions=np.asarray(actions), task_rewards=rewards)
        atomic_write_bytes(args.out, buffer.getvalue())
    print(
        f"{task}, seed {args.seed}, taken over at {args.at_s:g} s by the {args.model} model for {result['steps']} "
        f"steps: dm_control's reward x 1000 / steps {result['score']:.1f}, first full reward after "
        f"{result['first_full_reward_s']} s ({result['wall_s']:.0f} s wall)"
    )
    return result


if __name__ == "__main__":
    main()
