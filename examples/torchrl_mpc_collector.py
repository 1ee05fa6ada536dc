"""CEM-MPC inside TorchRL: collect with the true model, train a model from a replay buffer, plan with it.

    .venv/bin/python examples/torchrl_mpc_collector.py --steps 100 --particles 16

Prints the return of one collected batch for random actions, true-model MPC and learned-model MPC.
The defaults are tiny (seconds on a laptop); the paper's budgets are ``planner_preset(task)``.
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import torch
from torchrl.collectors import Collector  # TorchRL >= 0.13's name for SyncDataCollector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

import mbrl_gym  # noqa: F401  (registers the environments)
from mbrl_gym.envs import env_id, get_task_spec
from mbrl_gym.integrations.torchrl import (
    MPCPolicyModule,
    ReplayBufferSampler,
    make_torchrl_env,
    trajectories_from_tensordict,
    true_model_module,
)
from mbrl_gym.models import ModelConfig, TrainingConfig, train_model
from mbrl_gym.planning import LearnedDynamics, MPCPolicy, planner_preset


def collect(env, policy, steps: int):
    """One batch of ``steps`` frames; the collector resets the env at every episode end."""
    collector = Collector(env, policy, frames_per_batch=steps, total_frames=steps)
    batch = next(iter(collector)).clone()
    collector.shutdown()  # also closes env
    return batch


def main(argv: list[str] | None = None) -> dict[str, float]:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--task", default="cartpole-swingup")
    parser.add_argument("--steps", type=int, default=100, help="frames collected per policy")
    parser.add_argument("--episode-s", type=float, default=0.5, help="episode length in seconds")
    parser.add_argument("--particles", type=int, default=16, help="CEM particles per replan")
    parser.add_argument("--horizon-s", type=float, default=0.2, help="planning horizon in seconds")
    parser.add_argument("--updates", type=int, default=200, help="model training updates")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)

    config = planner_preset(args.task, n_particles=args.particles, horizon_s=args.horizon_s)
    spec = get_task_spec(args.task)
    control_dt = config.replan_interval_s or spec.default_control_dt
    env_kwargs = dict(control_timestep=control_dt, time_limit_s=args.episode_s)
    returns: dict[str, float] = {}

    torch.manual_seed(args.seed)
    random_env = make_torchrl_env(args.task, **env_kwargs)
    random_env.set_seed(args.seed)
    returns["random"] = collect(random_env, None, args.steps)["next", "reward"].sum().item()

    # The simulator copies the physics of one Gymnasium env, so the TorchRL env must wrap that instance.
    gym_env = gym.make(env_id(spec.domain, spec.task), **env_kwargs)
    env = make_torchrl_env(gym_env)
    env.set_seed(args.seed)
    data = collect(env, true_model_module(env, config, seed=args.seed), args.steps)
    returns["true_model"] = data["next", "reward"].sum().item()

    # The collected steps go into a replay buffer; the trainer draws its 1-step batches from it.
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(args.steps))
    buffer.extend(data)
    episodes = trajectories_from_tensordict(data, dt=control_dt)  # statistics and validation
    model_config = ModelConfig(hidden_sizes=(64, 64), n_members=3, dt=control_dt)
    training = TrainingConfig(
        n_updates=args.updates,
        eval_every=args.updates,
        batch_size=32,
        learning_rate=3e-3,
        trajectory_horizon_s=min(0.1, args.episode_s),
        seed=args.seed,
        device="cpu",
    )
    sampler = ReplayBufferSampler(buffer, dt=control_dt)
    fit = train_model(episodes, episodes, model_config, training, progress=False, sampler=sampler)

    dynamics = LearnedDynamics(fit.model, spec.reward, spec.action_low, spec.action_high, task=spec.name)
    learned_env = make_torchrl_env(args.task, **env_kwargs)
    learned_env.set_seed(args.seed)
    policy = MPCPolicyModule(MPCPolicy(dynamics, config, control_dt=control_dt, seed=args.seed))
    returns["learned_model"] = collect(learned_env, policy, args.steps)["next", "reward"].sum().item()

    for name, value in returns.items():
        print(f"{name:>14}: return {value:8.3f} over {args.steps} steps")
    return returns


if __name__ == "__main__":
    main()
