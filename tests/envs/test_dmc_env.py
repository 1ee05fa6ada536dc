"""DMCEnv against dm_control stepped directly: layout, timing, state, seeding, bad input, rendering."""

import gymnasium as gym
import numpy as np
import pytest
from dm_control import suite

from mbrl_gym.envs import DMCEnv, make_dmc_env


def dm_flat(time_step_observation, keys):
    return np.concatenate([np.asarray(time_step_observation[k], np.float64).ravel() for k in keys])


@pytest.mark.parametrize("name", ["walker-walk", "humanoid-stand", "finger-spin", "cartpole-swingup"])
def test_observation_is_dm_control_order_float32_and_matches_dm_control(name):
    domain, task = name.split("-")
    env = make_dmc_env(name)
    dm_env = suite.load(domain, task, task_kwargs={"random": 5})
    keys = list(dm_env.observation_spec())
    assert list(env.layout) == keys  # dm_control's order, not alphabetical
    if name == "walker-walk":
        assert keys == ["orientations", "height", "velocity"] and env.layout["height"] == slice(14, 15)
    obs, _ = env.reset(seed=5)
    ts = dm_env.reset()
    assert obs.dtype == np.float32 and obs.shape == env.observation_space.shape
    np.testing.assert_allclose(obs, dm_flat(ts.observation, keys), rtol=1e-6, atol=1e-6)
    rng = np.random.default_rng(0)
    for _ in range(20):
        action = rng.uniform(-1, 1, env.action_space.shape)
        obs, reward, *_, info = env.step(action.astype(np.float32))
        ts = dm_env.step(action.astype(np.float32))
        np.testing.assert_allclose(obs, dm_flat(ts.observation, keys), rtol=1e-5, atol=1e-5)
        assert info["task_reward"] == pytest.approx(ts.reward, abs=1e-6)


def test_control_timestep_sets_substeps_and_keeps_episode_seconds():
    env = gym.make("mbrl_gym/cartpole-swingup-v0", control_timestep=0.05)
    base = env.unwrapped
    assert base.n_substeps == 5 and base.dt == pytest.approx(0.05) and base.max_episode_steps == 200
    env.reset(seed=0)
    rewards, steps, info, truncated = [], 0, {}, False
    while not truncated:
        _, r, terminated, truncated, info = env.step(np.zeros(1, np.float32))
        rewards.append(r)
        steps += 1
        assert not terminated
    assert steps == 200
    assert info["score"] == pytest.approx(np.sum(rewards) * 1000 / 200)
    assert info["task_score"] == pytest.approx(info["dense_score"])  # exact reward on cartpole
    # Finger and walker fix their own control step in dm_control's loader; ours still changes.
    walker = gym.make("mbrl_gym/walker-walk-v0", control_timestep=0.01).unwrapped
    assert walker.n_substeps == 4 and walker.max_episode_steps == 2500
    finger = gym.make("mbrl_gym/finger-spin-v0", control_timestep=0.01).unwrapped
    assert finger.n_substeps == 1 and finger.max_episode_steps == 2000


def test_control_timestep_stepping_matches_physics_substeps():
    coarse = make_dmc_env("walker-stand", control_timestep=0.01)
    fine = make_dmc_env("walker-stand", control_timestep=0.0025)
    coarse.reset(seed=3)
    fine.reset(seed=3)
    action = np.full(6, 0.3, np.float32)
    for _ in range(5):
        obs_coarse, *_ = coarse.step(action)
        for _ in range(4):
            obs_fine, *_ = fine.step(action)
        np.testing.assert_array_equal(obs_coarse, obs_fine)


def test_control_timestep_not_a_multiple_is_a_clear_error():
    with pytest.raises(ValueError, match="not a whole multiple of cartpole-swingup's physics step 0.01"):
        gym.make("mbrl_gym/cartpole-swingup-v0", control_timestep=0.015)
    with pytest.raises(ValueError, match="positive"):
        make_dmc_env("cartpole-swingup", control_timestep=-0.01)


def test_state_round_trip_reproduces_the_next_observations_exactly():
    env = make_dmc_env("walker-walk")
    env.reset(seed=0)
    rng = np.random.default_rng(1)
    for _ in range(30):  # get into contact with the floor, where the warm start matters
        env.step(rng.uniform(-1, 1, 6).astype(np.float32))
    state = env.get_state()
    assert state.shape == (env.state_size,) and state.dtype == np.float64
    actions = rng.uniform(-1, 1, (10, 6)).astype(np.float32)
    first = [env.step(a)[0] for a in actions]
    obs_restored = env.set_state(state)
    np.testing.assert_array_equal(env.get_state(), state)
    again = [env.step(a)[0] for a in actions]
    np.testing.assert_array_equal(np.array(first), np.array(again))
    assert obs_restored.shape == env.observation_space.shape


def test_set_state_rejects_bad_states():
    env = make_dmc_env("cartpole-swingup")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="states have size"):
        env.set_state(np.zeros(3))
    bad = env.get_state()
    bad[1] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        env.set_state(bad)


def test_reset_seed_is_reproducible():
    env = gym.make("mbrl_gym/walker-walk-v0")
    a, _ = env.reset(seed=7)
    b, _ = env.reset(seed=7)
    c, _ = env.reset(seed=8)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    traj = []
    for _ in range(2):
        env.reset(seed=11)
        traj.append([env.step(np.full(6, 0.5, np.float32))[0] for _ in range(5)])
    np.testing.assert_array_equal(traj[0], traj[1])


def test_bad_actions_raise_clear_errors():
    env = gym.make("mbrl_gym/cartpole-swingup-v0")
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"takes actions of shape \(1,\)"):
        env.step(np.zeros(3, np.float32))
    with pytest.raises(ValueError, match="NaN"):
        env.step(np.array([np.nan], np.float32))
    with pytest.raises(ValueError, match=r"takes actions of shape \(1,\), got \['left'\]"):
        env.step(["left"])
    with pytest.raises(ValueError, match=r"got None as the action; cartpole-swingup takes actions of shape \(1,\)"):
        env.step(None)


def test_time_limit_shorter_than_a_control_step_is_refused_and_others_round_to_the_nearest_step():
    for too_short in (0.001, 0.0099, 0.0, -1.0):
        with pytest.raises(ValueError, match=r"shorter than one control step \(0.01 s\)"):
            make_dmc_env("cartpole-swingup", time_limit_s=too_short)
    for bad in (float("nan"), "1", True):
        with pytest.raises(ValueError, match="time_limit_s must be a number of seconds"):
            make_dmc_env("cartpole-swingup", time_limit_s=bad)
    # Episodes last whole control steps, the nearest number to the limit.
    for limit, steps in ((0.01, 1), (0.014, 1), (0.016, 2), (0.5, 50)):
        env = make_dmc_env("cartpole-swingup", time_limit_s=limit)
        env.reset(seed=0)
        n = 0
        truncated = False
        while not truncated:
            *_, truncated, _ = env.step(np.zeros(1, np.float32))
            n += 1
        assert n == steps == env.max_episode_steps
    assert make_dmc_env("cartpole-swingup", time_limit_s=float("inf")).max_episode_steps is None


def test_step_before_reset_and_after_episode_end_raises():
    env = make_dmc_env("cartpole-swingup", control_timestep=1.0)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(1, np.float32))
    env.reset(seed=0)
    for _ in range(10):
        *_, truncated, _ = env.step(np.zeros(1, np.float32))
    assert truncated
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(1, np.float32))


def test_reward_choice():
    env = gym.make("mbrl_gym/finger-spin-v0", reward="task").unwrapped
    env.reset(seed=0)
    _, r, *_, info = env.step(np.zeros(2, np.float32))
    assert r == info["task_reward"] and "dense_reward" in info
    with pytest.raises(ValueError, match="has no batched"):
        gym.make("mbrl_gym/cheetah-run-v0", reward="dense")
    with pytest.raises(ValueError, match="'dense' or 'task'"):
        gym.make("mbrl_gym/cartpole-swingup-v0", reward="sparse")
    # A task without a batched reward still works, on dm_control's reward.
    cheetah = gym.make("mbrl_gym/cheetah-run-v0")
    assert cheetah.unwrapped.reward_kind == "task" and not cheetah.unwrapped.spec_task.has_batched_reward
    cheetah.reset(seed=0)
    _, r, *_, info = cheetah.step(np.zeros(6, np.float32))
    assert r == info["task_reward"] and "dense_reward" not in info


def test_simulator_is_reachable():
    env = make_dmc_env("walker-walk", control_timestep=0.01)
    env.reset(seed=0)
    assert env.physics_dt == pytest.approx(0.0025)
    assert env.model.opt.timestep == pytest.approx(0.0025)
    assert env.data.qpos.shape == (env.model.nq,)
    assert env.physics.data.ptr is env.data


def test_render_rgb_array_or_clear_error():
    env = gym.make("mbrl_gym/cartpole-swingup-v0", render_mode="rgb_array", render_width=64, render_height=48)
    env.reset(seed=0)
    try:
        frame = env.render()
    except RuntimeError as error:
        assert "OpenGL" in str(error) and "osmesa" in str(error).lower()
        return
    assert frame.shape == (48, 64, 3) and frame.dtype == np.uint8 and frame.std() > 0
    with pytest.raises(ValueError, match="render_mode"):
        DMCEnv("cartpole", "swingup", render_mode="human")


def test_make_vec_steps_several_envs():
    envs = gym.make_vec("mbrl_gym/cartpole-swingup-v0", num_envs=3, vectorization_mode="sync")
    obs, _ = envs.reset(seed=0)
    assert obs.shape == (3, 5) and obs.dtype == np.float32
    obs, rewards, terminated, truncated, _ = envs.step(np.zeros((3, 1), np.float32))
    assert rewards.shape == (3,) and not terminated.any()
    envs.close()
