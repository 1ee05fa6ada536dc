"""Every registered id passes Gymnasium's and SB3's environment checkers."""

import warnings

import gymnasium as gym
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

from mbrl_gym.envs import registered_env_ids


@pytest.mark.parametrize("env_id", registered_env_ids())
def test_env_passes_gymnasium_and_sb3_checkers(env_id):
    env = gym.make(env_id, disable_env_checker=True).unwrapped
    with warnings.catch_warnings():
        warnings.simplefilter("error", category=UserWarning)  # checker warnings are failures here
        # dm_control observations are unbounded, as in every Gymnasium MuJoCo env.
        warnings.filterwarnings("ignore", message=".*infinity.*")
        # Advice, not contract: actions keep the task's own bounds (quadruped, lqr are not [-1, 1]).
        warnings.filterwarnings("ignore", message=".*recommend using a symmetric and normalized space.*")
        gym_check_env(env, skip_render_check=True)
    sb3_check_env(env, warn=False)
    env.close()
