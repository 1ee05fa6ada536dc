"""Learn a dynamics model from the experience of an SB3 agent, without changing the agent.

ModelLearningWrapper records every transition that passes through the environment and refits an ensemble
every --train-every steps; here SAC trains on the wrapped env as it would on the plain one.

.venv/bin/python examples/model_learning_wrapper.py                       # 5000 SAC steps, a few minutes
.venv/bin/python examples/model_learning_wrapper.py --steps 400 --train-every 200 --updates 100
"""

from __future__ import annotations

import argparse

import gymnasium as gym
from stable_baselines3 import SAC

import mbrl_gym  # noqa: F401  (registers the environments)
from mbrl_gym.models import model_preset
from mbrl_gym.wrappers import ModelLearningWrapper


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="cartpole-swingup")
    parser.add_argument("--steps", type=int, default=5_000, help="SAC training steps")
    parser.add_argument("--seconds", type=float, default=2.0, help="episode length in s")
    parser.add_argument("--train-every", type=int, default=1_000, help="env steps between model refits")
    parser.add_argument("--updates", type=int, default=500, help="gradient updates per refit")
    parser.add_argument("--members", type=int, help="ensemble members (default: Table 1's 5)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)

    # The task's Table 1 model, trained at the environment's control step with a short budget per refit.
    model_config, training = model_preset(args.task, "deterministic")
    env = gym.make(f"mbrl_gym/{args.task}-v0", time_limit_s=args.seconds)
    model_config = model_config.replace(
        dt=env.unwrapped.control_dt, **({"n_members": args.members} if args.members else {})
    )
    training = training.replace(
        n_updates=args.updates,
        eval_every=args.updates,
        seed=args.seed,
        device="cpu",
        multi_step_horizon=min(training.multi_step_horizon, 5),
    )
    env = ModelLearningWrapper(
        env, model_config, training, train_every=args.train_every, min_steps=min(args.train_every, 100)
    )

    # The agent sees an ordinary env; every train_every steps the wrapper refits env.model on all episodes so far.
    agent = SAC("MlpPolicy", env, learning_starts=min(1_000, args.steps // 2), seed=args.seed)
    agent.learn(args.steps)

    if env.model is None:  # fewer steps than train_every: fit once on what was recorded
        env.train_model()
    last = env.last_fit.history[-1]
    model = env.model
    print(
        f"{env.n_transitions} transitions in {len(env.episodes)} episodes; latest model: {model.n_members} members, "
        f"{model.dt:g} s step"
    )
    print(
        f"validation: 1-step MSE {last['one_step_mse']:.3g}, "
        f"{last['trajectory_steps']}-step trajectory MSE {last['trajectory_mse']:.3g} (normalised, ensemble mean)"
    )
    return {"transitions": env.n_transitions, "model": env.model, "trajectory_mse": last["trajectory_mse"]}


if __name__ == "__main__":
    main()
