"""Dyna style: train an SB3 agent inside a learned model, then evaluate it on the real environment.

1. A model is learned from random-action episodes (ModelLearningWrapper).
2. SAC trains in LearnedModelEnv: a Gymnasium env whose step is one ensemble member's prediction with the
   task's reward, starting from the real env's reset() observations. It never touches the simulator.
3. evaluate_policy scores the agent on the real env.

.venv/bin/python examples/dyna_learned_env.py                     # a few minutes
.venv/bin/python examples/dyna_learned_env.py --random-episodes 2 --updates 50 --agent-steps 200 --seconds 0.5
"""

from __future__ import annotations

import argparse

import gymnasium as gym
from stable_baselines3 import SAC
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor

import mbrl_gym  # noqa: F401  (registers the environments)
from mbrl_gym.models import model_preset
from mbrl_gym.wrappers import LearnedModelEnv, ModelLearningWrapper


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="cartpole-swingup")
    parser.add_argument("--random-episodes", type=int, default=20, help="real episodes of random actions")
    parser.add_argument("--updates", type=int, default=2_000, help="model gradient updates")
    parser.add_argument("--agent-steps", type=int, default=10_000, help="SAC steps inside the model")
    parser.add_argument("--seconds", type=float, default=2.0, help="episode length in s (real and imagined)")
    parser.add_argument("--eval-episodes", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)

    # 1. Real experience: random actions through the model-learning wrapper, one fit at the end.
    model_config, training = model_preset(args.task, "deterministic")
    real = gym.make(f"mbrl_gym/{args.task}-v0", time_limit_s=args.seconds)
    model_config = model_config.replace(dt=real.unwrapped.control_dt)
    training = training.replace(
        n_updates=args.updates,
        eval_every=args.updates,
        seed=args.seed,
        device="cpu",
        multi_step_horizon=min(training.multi_step_horizon, 5),
    )
    recorder = ModelLearningWrapper(real, model_config, training)
    recorder.action_space.seed(args.seed)
    for episode in range(args.random_episodes):
        recorder.reset(seed=args.seed + episode)
        done = False
        while not done:
            _, _, terminated, truncated, _ = recorder.step(recorder.action_space.sample())
            done = terminated or truncated
    fit = recorder.train_model()
    print(
        f"model fitted on {recorder.n_transitions} random transitions: "
        f"trajectory MSE {fit.history[-1]['trajectory_mse']:.3g}"
    )

    # 2. Imagination: episodes start from real reset() observations, then only the model steps.
    start_env = gym.make(f"mbrl_gym/{args.task}-v0", time_limit_s=args.seconds)
    imagined = LearnedModelEnv(
        fit.model, args.task, real_env=start_env, member="episode", max_episode_steps=real.unwrapped.max_episode_steps
    )
    agent = SAC("MlpPolicy", imagined, learning_starts=min(1_000, args.agent_steps // 2), seed=args.seed)
    agent.learn(args.agent_steps)

    # 3. The real test.
    test_env = Monitor(gym.make(f"mbrl_gym/{args.task}-v0", time_limit_s=args.seconds))
    real_return, _ = evaluate_policy(agent, test_env, n_eval_episodes=args.eval_episodes)
    model_return, _ = evaluate_policy(agent, Monitor(imagined), n_eval_episodes=args.eval_episodes)
    steps = real.unwrapped.max_episode_steps
    print(
        f"SAC trained for {args.agent_steps} steps in the model: return {model_return:.1f} in the model, "
        f"{real_return:.1f} on the real env (normalised {1000 * real_return / steps:.1f})"
    )
    return {"real_return": real_return, "model_return": model_return}


if __name__ == "__main__":
    main()
