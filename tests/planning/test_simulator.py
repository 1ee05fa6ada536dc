"""SimulatorDynamics against stepping the Gymnasium environment with the same actions."""

import mujoco
import numpy as np
import pytest
import torch

from mbrl_gym.envs import make_dmc_env
from mbrl_gym.planning import SimulatorDynamics

TASKS = [
    ("cartpole-swingup", 0.01),
    ("cartpole-two_poles", 0.01),
    ("finger-spin", 0.02),
    ("finger-turn_easy", 0.01),
    ("ball_in_cup-catch", 0.04),
    ("walker-walk", 0.01),
    ("walker-run", 0.025),
    ("humanoid-stand", 0.02),
    ("pendulum-swingup", 0.02),
    ("reacher-hard", 0.02),
]


def replay(env, state, actions):
    """Observations (float64) and dense rewards of stepping the env from ``state``."""
    env.set_state(state)
    obs, rewards = [], []
    for action in actions:
        _, r, *_ = env.step(action)
        obs.append(env.observation(np.float64))
        rewards.append(r)
    return np.array(obs), np.array(rewards)


@pytest.mark.parametrize("name,dt", TASKS)
def test_rollout_equals_stepping_the_environment(name, dt):
    env = make_dmc_env(name, control_timestep=dt)
    env.reset(seed=3)
    rng = np.random.default_rng(0)
    for _ in range(15):
        env.step(rng.uniform(-1, 1, env.action_space.shape).astype(np.float32))
    dynamics = SimulatorDynamics(env)
    assert dynamics.dt == pytest.approx(dt)
    start = dynamics.start_state(env.observation())
    actions = rng.uniform(-1, 1, (3, 12, *env.action_space.shape)).astype(np.float32)
    rollout = dynamics.rollout(start, torch.from_numpy(actions))
    assert rollout.observations.shape == (1, 3, 12, env.layout.dim)
    assert rollout.rewards.shape == (1, 3, 12) and bool(rollout.valid.all())
    for b in range(3):
        obs, rewards = replay(env, start, actions[b])
        np.testing.assert_allclose(rollout.observations[0, b].numpy(), obs, rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(rollout.rewards[0, b].numpy(), rewards, rtol=0, atol=1e-6)


def test_every_task_with_a_batched_reward_can_be_planned_with():
    from dm_control import suite

    from mbrl_gym.envs import get_task_spec

    names = [f"{d}-{t}" for d, t in suite.ALL_TASKS if get_task_spec(f"{d}-{t}").has_batched_reward]
    assert len(names) >= 19
    for name in names:
        env = make_dmc_env(name)
        env.reset(seed=0)
        dynamics = SimulatorDynamics(env)
        actions = np.zeros((2, 3, *env.action_space.shape), np.float32)
        start = dynamics.start_state(env.observation())
        rollout = dynamics.rollout(start, torch.from_numpy(actions))
        obs, rewards = replay(env, start, actions[0])
        np.testing.assert_allclose(rollout.observations[0, 0].numpy(), obs, rtol=1e-6, atol=1e-6, err_msg=name)
        np.testing.assert_allclose(rollout.rewards[0, 1].numpy(), rewards, atol=1e-6, err_msg=name)


def test_rollout_follows_per_episode_model_changes():
    # finger-turn moves and resizes its target at every reset; rollouts must see the new one.
    env = make_dmc_env("finger-turn_hard")
    dynamics = SimulatorDynamics(env)
    actions = np.random.default_rng(1).uniform(-1, 1, (1, 5, 2)).astype(np.float32)
    for seed in (0, 1):
        env.reset(seed=seed)
        start = dynamics.start_state(env.observation())
        rollout = dynamics.rollout(start, torch.from_numpy(actions))
        obs, _ = replay(env, start, actions[0])
        np.testing.assert_allclose(rollout.observations[0, 0].numpy(), obs, rtol=1e-6, atol=1e-6)


def test_coarser_dynamics_step_than_control_step():
    env = make_dmc_env("ball_in_cup-catch", control_timestep=0.01)
    coarse = make_dmc_env("ball_in_cup-catch", control_timestep=0.04)
    env.reset(seed=0)
    coarse.reset(seed=0)
    dynamics = SimulatorDynamics(env, dt=0.04)
    actions = np.full((1, 4, 2), 0.3, np.float32)
    rollout = dynamics.rollout(dynamics.start_state(env.observation()), torch.from_numpy(actions))
    obs, _ = replay(coarse, env.get_state(), actions[0])
    np.testing.assert_allclose(rollout.observations[0, 0].numpy(), obs, rtol=1e-6, atol=1e-6)


def test_diverging_rollouts_are_marked_invalid():
    env = make_dmc_env("walker-walk", control_timestep=0.01)
    env.reset(seed=0)
    dynamics = SimulatorDynamics(env)
    start = env.get_state()
    full, _ = env.split_state(start)
    full[1 + env.model.nq] = 1e12  # a huge velocity: MuJoCo flags the simulation as unstable
    rollout = dynamics.rollout(start, torch.zeros(2, 5, 6))
    assert not bool(rollout.valid.any())


def test_bad_inputs_give_clear_errors():
    env = make_dmc_env("cartpole-swingup")
    env.reset(seed=0)
    dynamics = SimulatorDynamics(env)
    with pytest.raises(ValueError, match="does not match the bound environment"):
        dynamics.start_state(np.zeros(5, np.float32) + 3)
    with pytest.raises(ValueError, match=r"actions must be \[B, T, 1\]"):
        dynamics.rollout(env.get_state(), torch.zeros(2, 5, 3))
    with pytest.raises(ValueError, match="start state must have shape"):
        dynamics.rollout(np.zeros(3), torch.zeros(2, 5, 1))
    with pytest.raises(ValueError, match="has no batched reward"):
        SimulatorDynamics(make_dmc_env("cheetah-run"))
    with pytest.raises(ValueError, match="not a whole multiple"):
        SimulatorDynamics(env, dt=0.015)


def test_reward_options_score_rollouts_with_the_planners_objective():
    # A spinner turning at 18 rad/s: dm_control's goal (15) is met, the 20 rad/s objective is not.
    env = make_dmc_env("finger-spin", control_timestep=0.01)
    env.reset(seed=0)
    env.physics.named.data.qvel["hinge"] = -18.0
    mujoco.mj_forward(env.model, env.data)
    obs = env.observation()
    actions = torch.zeros(1, 3, 2)
    plain = SimulatorDynamics(env, n_threads=1)
    margin = SimulatorDynamics(env, n_threads=1, reward_options={"spin_velocity": 20.0})
    assert margin.reward.options == {"spin_velocity": 20.0} and plain.reward.options == {}
    plain_rollout = plain.rollout(plain.start_state(obs), actions)
    margin_rollout = margin.rollout(margin.start_state(obs), actions)
    torch.testing.assert_close(plain_rollout.observations, margin_rollout.observations)
    hinge = margin_rollout.observations[0, 0, :, env.spec_task.layout["velocity"].start + 2].double()
    assert bool((hinge < -15).all() and (hinge > -20).all())
    torch.testing.assert_close(plain_rollout.rewards[0, 0].double(), torch.ones(3, dtype=torch.float64))
    torch.testing.assert_close(margin_rollout.rewards[0, 0].double(), -hinge / 20.0, rtol=0, atol=1e-6)
