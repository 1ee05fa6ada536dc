import json

import gymnasium as gym
import pytest
from dm_control import suite

import mbrl_gym
from mbrl_gym.envs import get_task_spec, parse_task_name, register_envs, registered_env_ids


def test_every_suite_task_is_registered_idempotently():
    ids = registered_env_ids()
    assert len(ids) == len(suite.ALL_TASKS)
    for id_ in ids:
        assert id_ in gym.registry
    assert register_envs() == ids  # a second registration changes nothing
    assert mbrl_gym.register_envs() == ids
    for required in [
        "cartpole-swingup",
        "finger-spin",
        "ball_in_cup-catch",
        "walker-stand",
        "walker-walk",
        "walker-run",
        "humanoid-stand",
    ]:
        assert f"mbrl_gym/{required}-v0" in ids


def test_spec_serialises_to_json_with_string_entry_point_and_kwargs():
    env = gym.make("mbrl_gym/ball_in_cup-catch-v0", control_timestep=0.01)
    text = env.spec.to_json()
    data = json.loads(text)
    assert data["entry_point"] == "mbrl_gym.envs.dmc_env:DMCEnv"
    assert data["kwargs"] == {"domain_name": "ball_in_cup", "task_name": "catch", "control_timestep": 0.01}
    again = gym.make(gym.envs.registration.EnvSpec.from_json(text))
    assert again.unwrapped.dt == pytest.approx(0.01)


def test_unknown_names_give_clear_errors():
    with pytest.raises(ValueError, match="did you mean cartpole-swingup"):
        get_task_spec("cartpole-swingupp")
    with pytest.raises(ValueError, match="unknown task"):
        parse_task_name("not-a-task")
    with pytest.raises(gym.error.Error):
        gym.make("mbrl_gym/not-a-task-v0")
    assert parse_task_name("mbrl_gym/walker-walk-v0") == ("walker", "walk")


def test_task_spec_timing_and_sizes_follow_dm_control():
    spec = get_task_spec("walker-walk")
    assert (spec.obs_dim, spec.action_dim) == (24, 6)
    assert spec.physics_dt == pytest.approx(0.0025) and spec.default_control_dt == pytest.approx(0.025)
    assert spec.time_limit_s == pytest.approx(25.0) and spec.episode_steps() == 1000
    assert spec.episode_steps(0.01) == 2500
    sizes = {"cartpole-swingup": 5, "finger-spin": 9, "ball_in_cup-catch": 8, "humanoid-stand": 67}
    for name, size in sizes.items():
        assert get_task_spec(name).obs_dim == size
