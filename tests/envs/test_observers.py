"""Batched observers reproduce dm_control's observations from MuJoCo arrays."""

import numpy as np
import pytest

from mbrl_gym.envs import make_dmc_env
from mbrl_gym.envs.observers import BatchedFields, observer_for

TASKS = [
    "cartpole-swingup",
    "cartpole-three_poles",
    "finger-spin",
    "finger-turn_hard",
    "ball_in_cup-catch",
    "walker-walk",
    "humanoid-stand",
    "pendulum-swingup",
    "reacher-hard",
]


@pytest.mark.parametrize("name", TASKS)
def test_observer_matches_env_observation_along_a_rollout(name):
    env = make_dmc_env(name)
    env.reset(seed=4)
    observer = observer_for(env.spec_task.domain, env.spec_task.task)
    assert observer is not None
    rng = np.random.default_rng(0)
    for _ in range(25):
        obs, *_ = env.step(rng.uniform(-1, 1, env.action_space.shape).astype(np.float32))
        fields = BatchedFields.from_data(env.model, env.data, observer.fields)
        got = observer(fields, env.layout)
        assert got.shape == (1, env.layout.dim)
        expected = env.layout.flatten(env._dm_env.task.get_observation(env.physics))
        np.testing.assert_allclose(got[0], expected, rtol=0, atol=1e-12)
        np.testing.assert_allclose(got[0], obs, rtol=1e-6, atol=1e-6)


def test_every_task_with_a_batched_reward_has_an_observer():
    from dm_control import suite

    from mbrl_gym.envs import get_task_spec

    for domain, task in suite.ALL_TASKS:
        if get_task_spec(f"{domain}-{task}").has_batched_reward:
            assert observer_for(domain, task) is not None, f"{domain}-{task}"
