"""How much of a task's state space one random episode covers, white noise against colored noise.

The first model of `mbrl-gym learn` is fitted on random episodes alone, so what they visit is all it knows. This
plays ``--episodes`` random episodes per noise colour (beta 0 is the agent's default, uniform white noise; the
others are ``AgentConfig.initial_noise_beta``) from the same reset seeds and prints, per observation entry, the
range each covered (min to max), and the fraction of steps a chosen entry spent beyond a threshold:

    python examples/random_episode_coverage.py --task reacher-hard --time-limit-s 10 --betas 0 1 2 \
        --entry position:1 --beyond 2.7

(reacher's wrist, ``position[1]``, is limited to +-160 degrees, about +-2.8 rad: the fraction is time spent at a
joint limit).
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np

import mbrl_gym  # noqa: F401  (registers the environments)
from mbrl_gym.agents.exploration import ColoredNoisePolicy, UniformRandomPolicy
from mbrl_gym.envs import get_task_spec


def random_episode(env: gym.Env, beta: float, seed: int) -> np.ndarray:
    """The observations ``[T + 1, O]`` of one episode of random actions of colour ``beta`` from reset ``seed``."""
    base = env.unwrapped
    low, high = base.action_space.low, base.action_space.high
    steps = base.max_episode_steps or 1000
    policy = UniformRandomPolicy(low, high, seed) if beta == 0 else ColoredNoisePolicy(low, high, beta, steps, seed)
    obs, _ = env.reset(seed=seed)
    observations = [obs]
    for _ in range(steps):
        obs, _, terminated, truncated, _ = env.step(policy.predict(obs)[0])
        observations.append(obs)
        if terminated or truncated:
            break
    return np.asarray(observations)


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", default="reacher-hard")
    parser.add_argument("--time-limit-s", type=float, default=None, help="episode length (default dm_control's)")
    parser.add_argument("--betas", type=float, nargs="+", default=[0.0, 2.0], help="noise colours (0: white)")
    parser.add_argument("--episodes", type=int, default=3, help="reset seeds 0 .. N-1, the same for every colour")
    parser.add_argument("--entry", default="position:1", help="KEY:INDEX of the observation entry to threshold")
    parser.add_argument("--beyond", type=float, default=2.7, help="count steps where |entry| exceeds this")
    args = parser.parse_args(argv)
    spec = get_task_spec(args.task)
    key, _, index = args.entry.partition(":")
    column = spec.layout[key].start + int(index or 0)
    labels = [f"{k}[{i}]" for k, size in spec.layout.sizes().items() for i in range(size)]
    kwargs = {} if args.time_limit_s is None else {"time_limit_s": args.time_limit_s}
    env = gym.make(spec.env_id, **kwargs)
    results: dict = {}
    try:
        for beta in args.betas:
            for seed in range(args.episodes):
                obs = random_episode(env, beta, seed)
                beyond = float((np.abs(obs[:, column]) > args.beyond).mean())
                results[(beta, seed)] = {"low": obs.min(0), "high": obs.max(0), "beyond": beyond}
                ranges = ", ".join(
                    f"{label} {lo:.2f}..{hi:.2f}" for label, lo, hi in zip(labels, obs.min(0), obs.max(0), strict=True)
                )
                share = f"|{labels[column]}| > {args.beyond:g} in {beyond:.0%} of steps"
                print(f"beta {beta:g}, seed {seed}: {share}; {ranges}")
    finally:
        env.close()
    return results


if __name__ == "__main__":
    main()
