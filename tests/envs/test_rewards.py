"""Batched rewards against dm_control's own reward along random rollouts, and their contracts."""

import typing

import gymnasium as gym
import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from mbrl_gym.envs import get_task_spec
from mbrl_gym.envs.rewards import RewardFidelity, parse_reward_option
from mbrl_gym.envs.task_spec import task_reward

EXACT_TASKS = [
    "cartpole-swingup",
    "cartpole-balance",
    "cartpole-swingup_sparse",
    "cartpole-balance_sparse",
    "cartpole-two_poles",
    "cartpole-three_poles",
    "walker-stand",
    "walker-walk",
    "walker-run",
    "humanoid-stand",
    "humanoid-walk",
    "humanoid-run",
    "pendulum-swingup",
]
ALL_REWARD_TASKS = EXACT_TASKS + [
    "reacher-easy",
    "reacher-hard",
    "finger-spin",
    "finger-turn_easy",
    "finger-turn_hard",
    "ball_in_cup-catch",
]


def rollout(name, steps, seed, extra=None):
    """Random-action rollout; returns next observations, actions, dm_control rewards, extras."""
    env = gym.make(f"mbrl_gym/{name}-v0")
    env.action_space.seed(seed)
    obs, _ = env.reset(seed=seed)
    out = {"obs": [], "act": [], "task": [], "dense": [], "extra": []}
    for _ in range(steps):
        action = env.action_space.sample()
        obs, _, terminated, truncated, info = env.step(action)
        out["obs"].append(obs)
        out["act"].append(action)
        out["task"].append(info["task_reward"])
        out["dense"].append(info["dense_reward"])
        if extra is not None:
            out["extra"].append(extra(env.unwrapped))
        if terminated or truncated:
            obs, _ = env.reset()
    env.close()
    return {k: np.asarray(v) for k, v in out.items()}


@pytest.mark.parametrize("name", EXACT_TASKS)
def test_exact_reward_equals_dm_control_along_random_rollouts(name):
    spec = get_task_spec(name)
    assert spec.reward.kind == "exact"
    data = rollout(name, steps=150, seed=1)
    # The env's own dense reward (computed on float64 observations) equals dm_control's.
    np.testing.assert_allclose(data["dense"], data["task"], atol=1e-6, rtol=0)
    # The float32 observations the env returns give the same reward to 1e-5 (rounding only).
    np.testing.assert_allclose(spec.reward(data["obs"], data["act"]), data["task"], atol=1e-5, rtol=0)


@pytest.mark.parametrize("name", ["walker-walk", "walker-run"])
def test_walker_centre_of_mass_velocity_from_the_observation_equals_dm_controls_sensor(name):
    def com_velocity(env):
        return env.physics.named.data.sensordata["torso_subtreelinvel"][0]

    spec = get_task_spec(name)
    data = rollout(name, steps=150, seed=2, extra=com_velocity)
    obs = data["obs"].astype(np.float64)
    reconstructed = spec.reward.centre_of_mass_velocity(
        spec.reward.obs(obs, "orientations"), spec.reward.obs(obs, "velocity")
    )
    assert np.abs(data["extra"]).max() > 0.5  # the walker moves, so the check has teeth
    np.testing.assert_allclose(reconstructed, data["extra"], atol=1e-5, rtol=0)  # float32 observations
    # dm_control's formula given its own velocity is the reward, and the torso's velocity is not the same thing.
    np.testing.assert_allclose(spec.reward.reward_given_velocity(obs, data["extra"]), data["task"], atol=1e-5, rtol=0)
    torso = spec.reward.reward_given_velocity(obs, spec.reward.obs(obs, "velocity")[..., 1])
    assert np.max(np.abs(torso - data["task"])) > 1e-3


def test_walker_linearised_levers_equal_the_tree_walk():
    centre = get_task_spec("walker-run").reward.centre_of_mass_velocity
    orientations = np.random.default_rng(0).normal(size=(6, 14))  # any values: the map is affine in them
    np.testing.assert_allclose(
        orientations @ centre._lever_slope + centre._lever_offset, centre.levers(orientations), atol=1e-12
    )
    qvel = np.random.default_rng(1).normal(size=(6, 9))
    got = centre(torch.from_numpy(orientations), torch.from_numpy(qvel)).numpy()
    np.testing.assert_allclose(got, centre(orientations, qvel), atol=1e-12)


@pytest.mark.parametrize("name", ALL_REWARD_TASKS)
def test_numpy_and_torch_give_the_same_batched_reward(name):
    spec = get_task_spec(name)
    data = rollout(name, steps=40, seed=3)
    obs = np.stack([data["obs"], data["obs"][::-1]])  # [2, T, obs_dim]: leading batch axes
    act = np.stack([data["act"], data["act"][::-1]])
    expected = spec.reward(obs.astype(np.float64), act.astype(np.float64))
    assert expected.shape == obs.shape[:2]
    got64 = spec.reward(torch.from_numpy(obs.astype(np.float64)), torch.from_numpy(act.astype(np.float64)))
    np.testing.assert_allclose(got64.numpy(), expected, atol=1e-12, rtol=0)
    got32 = spec.reward(torch.from_numpy(obs), torch.from_numpy(act))
    assert got32.dtype == torch.float32
    np.testing.assert_allclose(got32.numpy(), expected, atol=1e-5, rtol=0)


@pytest.mark.parametrize("name", ALL_REWARD_TASKS)
def test_rewards_are_bounded_in_unit_interval(name):
    spec = get_task_spec(name)

    @settings(max_examples=30, deadline=None)
    @given(
        obs=arrays(np.float64, (8, spec.obs_dim), elements=st.floats(-50, 50)),
        act=arrays(np.float64, (8, spec.action_dim), elements=st.floats(-1, 1)),
    )
    def check(obs, act):
        r = spec.reward(obs, act)
        assert r.shape == (8,)
        assert np.all((r >= 0) & (r <= 1))

    check()


def test_reward_rejects_wrong_shapes_and_mixed_kinds():
    spec = get_task_spec("cartpole-swingup")
    with pytest.raises(ValueError, match="last dimension 5"):
        spec.reward(np.zeros((3, 4)), np.zeros((3, 1)))
    with pytest.raises(ValueError, match="last dimension 1"):
        spec.reward(np.zeros((3, 5)), np.zeros((3, 2)))
    with pytest.raises(TypeError, match="one NumPy array and one torch tensor"):
        spec.reward(torch.zeros(3, 5), np.zeros((3, 1)))


def test_every_batched_reward_names_its_fidelity_and_dense_names_no_kind():
    kinds = {}
    for task in ALL_REWARD_TASKS:
        kinds[task] = get_task_spec(task).reward.kind
        assert kinds[task] in typing.get_args(RewardFidelity), task
    assert kinds["finger-spin"] == kinds["finger-turn_easy"] == kinds["ball_in_cup-catch"] == "surrogate"
    assert kinds["reacher-easy"] == kinds["reacher-hard"] == "surrogate"
    assert (
        kinds["cartpole-swingup"] == kinds["pendulum-swingup"] == "exact"
        and kinds["walker-walk"] == kinds["walker-run"] == "exact"
    )


def finger_spin_observations(hinge_velocity: list[float]) -> np.ndarray:
    """finger-spin observations, zero but the spinner's hinge velocity (rad/s)."""
    spec = get_task_spec("finger-spin")
    obs = np.zeros((len(hinge_velocity), spec.obs_dim))
    obs[:, spec.layout["velocity"].start + 2] = hinge_velocity
    return obs


def test_finger_spin_surrogate_reward_is_one_at_goal_and_falls_with_distance():
    spec = get_task_spec("finger-spin")
    hinge = np.array([-30.0, -15.0, -10.0, -5.0, 0.0, 5.0])
    obs = finger_spin_observations(hinge)
    r = spec.reward(obs, np.zeros((len(hinge), 2)))
    # dm_control's sparse reward is 1 exactly where hinge velocity <= -15 rad/s.
    np.testing.assert_allclose(r, [1.0, 1.0, 10 / 15, 5 / 15, 0.0, 0.0], atol=1e-12)


@pytest.mark.parametrize("name", ["reacher-easy", "reacher-hard"])
def test_reacher_surrogate_reward_is_half_in_target_and_half_linear_in_distance(name):
    env = gym.make(f"mbrl_gym/{name}-v0").unwrapped
    env.reset(seed=0)
    spec, physics = env.spec_task, env.physics
    radii = physics.named.model.geom_size["target", 0] + physics.named.model.geom_size["finger", 0]
    finger = physics.named.data.geom_xpos["finger", :2].copy()
    rewards, expected, dm_rewards = [], [], []
    # The target on the fingertip, then moved away from it along x (the arm stays put).
    for dx in [0.0, 0.5 * radii, radii + 0.01, radii + 0.1, radii + 0.3, radii + 0.5]:
        physics.named.model.geom_pos["target", :2] = finger + np.array([dx, 0.0])
        physics.forward()
        dm_rewards.append(env._dm_env.task.get_reward(physics))  # dm_control's own sparse reward
        rewards.append(float(spec.reward(env.observation().astype(np.float64), np.zeros(2))))
        expected.append(0.5 * dm_rewards[-1] + 0.5 * max(0.0, 1.0 - dx / 0.4))
    np.testing.assert_allclose(dm_rewards, [1, 1, 0, 0, 0, 0])
    np.testing.assert_allclose(rewards, expected, atol=1e-6)
    assert rewards[0] == 1.0 and rewards[-1] == 0.0
    assert rewards[1] > 0.9 and rewards[2] < 0.5  # inside the target is worth twice the nearest outside
    env.close()


def test_ball_in_cup_surrogate_reward_is_one_in_cup_and_falls_with_distance():
    env = gym.make("mbrl_gym/ball_in_cup-catch-v0").unwrapped
    env.reset(seed=0)
    spec = env.spec_task
    physics = env.physics
    target_offset = physics.named.model.site_pos["target"][[0, 2]] + physics.named.model.body_pos["cup"][[0, 2]]
    target_offset -= physics.named.model.body_pos["ball"][[0, 2]]
    rewards, in_target = [], []
    # Ball exactly at the target, then moved away from it along z.
    for dz in [0.0, 0.01, 0.05, 0.1, 0.2, 0.4]:
        qpos = physics.data.qpos.copy()
        qpos[2:4] = qpos[0:2] + target_offset + np.array([0.0, dz])
        with physics.reset_context():
            physics.data.qpos[:] = qpos
            physics.data.qvel[:] = 0
        in_target.append(physics.in_target())  # dm_control's own test
        obs = env.observation().astype(np.float64)
        rewards.append(float(spec.reward(obs, np.zeros(2))))
    assert in_target[0] == 1.0 and rewards[0] == 1.0
    assert in_target[-1] == 0.0
    assert all(a >= b for a, b in zip(rewards, rewards[1:], strict=False))
    assert rewards[-1] < 0.1
    env.close()


def _ball_at(env, relative_xz):
    """The observation with the cup at rest at the origin and the ball centre at ``relative_xz`` in the cup's
    frame (m), and dm_control's ``in_target`` there."""
    physics = env.physics
    named = physics.named.model
    ball_in_cup_frame = named.body_pos["ball"][[0, 2]] - named.body_pos["cup"][[0, 2]]
    with physics.reset_context():
        physics.data.qpos[:] = 0.0
        physics.data.qpos[2:4] = np.asarray(relative_xz) - ball_in_cup_frame
        physics.data.qvel[:] = 0.0
    return env.observation().astype(np.float64), physics.in_target()


def test_ball_in_cup_rim_path_is_one_where_dm_control_says_in_target_and_takes_the_way_over_the_rim():
    env = gym.make("mbrl_gym/ball_in_cup-catch-v0").unwrapped
    env.reset(seed=0)
    straight = env.spec_task.reward
    rim = task_reward("ball_in_cup-catch", {"rim_path": 1})
    assert rim.options == {"rim_path": 1} and "over the rim" in repr(rim)
    act = np.zeros(2)
    # On a grid around the cup, 1 exactly where dm_control's own test puts the ball in the cup.
    for x in np.linspace(-0.1, 0.1, 21):
        for z in np.linspace(-0.2, 0.1, 31):
            obs, in_target = _ball_at(env, (x, z))
            assert (rim(obs, act) == 1.0) == bool(in_target) == (straight(obs, act) == 1.0), (x, z)
    # Closed form from ball_in_cup.xml: the wall capsules' tops at z = 0 (radius 0.008), the ball's radius 0.025,
    # so a centre clears the rim at z = 0.033; the target box for the centre tops out at z = -0.025.
    clear, box_top, gaussian = 0.033, -0.025, lambda d: 0.1 ** ((d / 0.3) ** 2)
    under, _ = _ball_at(env, (0.0, -0.15))  # beneath the cup's bottom: up past it, over the rim, down in
    np.testing.assert_allclose(rim(under, act), gaussian((clear + 0.15) + (clear - box_top)), atol=1e-12)
    beside, _ = _ball_at(env, (0.1, -0.05))  # level with the target, outside the wall
    np.testing.assert_allclose(rim(beside, act), gaussian(np.hypot(0.075, clear + 0.05) + clear - box_top), atol=1e-12)
    assert rim(under, act) < 0.25 < 0.85 < straight(under, act)
    # Straight above the opening both agree, and the way around meets it continuously at the column's edge.
    above, _ = _ball_at(env, (0.0, 0.08))
    assert rim(above, act) == straight(above, act)
    inner, _ = _ball_at(env, (0.025, 0.08))
    outer, _ = _ball_at(env, (0.025 + 1e-9, 0.08))
    np.testing.assert_allclose(rim(outer, act), rim(inner, act), atol=1e-6)
    # Batched, NumPy and torch alike, along a random rollout.
    data = rollout("ball_in_cup-catch", steps=60, seed=4)
    expected = rim(data["obs"].astype(np.float64), data["act"].astype(np.float64))
    got = rim(torch.from_numpy(data["obs"].astype(np.float64)), torch.from_numpy(data["act"].astype(np.float64)))
    np.testing.assert_allclose(got.numpy(), expected, atol=1e-12)
    assert np.all(expected <= straight(data["obs"].astype(np.float64), data["act"].astype(np.float64)) + 1e-12)
    with pytest.raises(ValueError, match="rim_path is 1 \\(on\\) or 0 \\(off\\)"):
        task_reward("ball_in_cup-catch", {"rim_path": 0.5})
    env.close()


def test_ball_in_cup_margin_m_widens_the_gaussian_and_keeps_the_goal():
    env = gym.make("mbrl_gym/ball_in_cup-catch-v0").unwrapped
    env.reset(seed=0)
    wide = task_reward("ball_in_cup-catch", {"rim_path": 1, "margin_m": 0.6})
    assert wide.options == {"rim_path": 1, "margin_m": 0.6} and "over the rim (0.1 at 0.6 m)" in repr(wide)
    act = np.zeros(2)
    # The closed form of the rim test, with 0.1 reached at 0.6 m instead of 0.3 m.
    under, _ = _ball_at(env, (0.0, -0.15))
    np.testing.assert_allclose(wide(under, act), 0.1 ** (((0.033 + 0.15) + 0.058) / 0.6) ** 2, atol=1e-12)
    # The goal is where it was: 1 in the cup only.
    for xz in [(0.0, -0.05), (0.0, 0.08), (0.1, -0.05)]:
        obs, in_target = _ball_at(env, xz)
        assert (wide(obs, act) == 1.0) == bool(in_target), xz
    straight_wide = task_reward("ball_in_cup-catch", {"margin_m": 0.6})
    np.testing.assert_allclose(
        straight_wide(under, act), env.spec_task.reward(under, act) ** 0.25, atol=1e-12
    )  # doubling the margin takes the fourth root of the Gaussian
    for bad in (0.0, -0.3, float("nan")):
        with pytest.raises(ValueError, match="margin_m must be a positive distance in m"):
            task_reward("ball_in_cup-catch", {"margin_m": bad})
    env.close()


def test_finger_spin_spin_velocity_option_moves_where_the_reward_reaches_one():
    spec = get_task_spec("finger-spin")
    obs = finger_spin_observations([-30.0, -20.0, -15.0, -10.0, 0.0, 5.0])
    margin = task_reward("finger-spin", {"spin_velocity": 20.0})
    # 1 only at 20 rad/s and faster, where dm_control's sparse reward (1 at 15 and faster) is 1 as well.
    np.testing.assert_allclose(margin(obs, np.zeros((6, 2))), [1.0, 1.0, 0.75, 0.5, 0.0, 0.0], atol=1e-12)
    assert margin.options == {"spin_velocity": 20.0} and "20 rad/s" in repr(margin)
    # The spec's reward is untouched, and no options give it back.
    assert spec.reward.options == {} and spec.reward.spin_velocity == 15.0
    assert task_reward("finger-spin") is spec.reward and task_reward("finger-spin", {}) is spec.reward
    torch_obs = torch.as_tensor(obs, dtype=torch.float32)
    np.testing.assert_allclose(margin(torch_obs, torch.zeros(6, 2)).numpy(), margin(obs, np.zeros((6, 2))), atol=1e-6)


def test_a_reward_option_is_parsed_from_name_equals_number_and_a_malformed_one_is_refused():
    assert parse_reward_option("spin_velocity=20") == ("spin_velocity", 20.0)
    assert parse_reward_option(" margin_m =5e-1") == ("margin_m", 0.5)
    for text in ("rim_path", "=1", "rim_path=", "rim_path=yes", "a=1=2", "rim_path=nan", "margin_m=inf"):
        with pytest.raises(ValueError, match=f"expected NAME=NUMBER.*got {text!r}"):
            parse_reward_option(text)
    # Well formed, so parsed; the reward refuses the name (the test below), not the parser.
    assert task_reward("finger-spin", dict([parse_reward_option("spin_velocity=15")])).options == {
        "spin_velocity": 15.0
    }


def test_reward_options_a_reward_does_not_take_are_refused_by_name():
    with pytest.raises(ValueError, match=r"finger-spin's reward takes no option\(s\) \['speed'\].*spin_velocity"):
        task_reward("finger-spin", {"speed": 20.0})
    with pytest.raises(ValueError, match=r"cartpole-swingup's reward takes no option.*takes: none"):
        task_reward("cartpole-swingup", {"spin_velocity": 20.0})
    with pytest.raises(ValueError, match="positive speed in rad/s"):
        task_reward("finger-spin", {"spin_velocity": 0.0})
    with pytest.raises(ValueError, match="has no batched reward"):
        task_reward("swimmer-swimmer6", {"spin_velocity": 20.0})
