"""record_episode's exploration noise: the AR(1) law of CorrelatedNoise, and the actions it leaves in an episode."""

import math

import gymnasium as gym
import numpy as np
import pytest

from mbrl_gym.data.rollout import CorrelatedNoise, record_episode


def make_env(time_limit_s=2.0):
    return gym.make("mbrl_gym/cartpole-swingup-v0", control_timestep=0.05, time_limit_s=time_limit_s)


class Still:
    """Asks for no push at all, so a recorded action is the noise alone (clipped)."""

    def predict(self, observation, state=None, episode_start=None, deterministic=False):
        return np.zeros(1, dtype=np.float32), None


def autocorrelation(x: np.ndarray, lag: int) -> float:
    x = x - x.mean()
    return float((x[:-lag] * x[lag:]).mean() / x.var())


def test_correlated_noise_has_its_std_and_decays_as_exp_of_minus_lag_over_the_correlation_time():
    noise = CorrelatedNoise(std=0.5, correlation_s=0.2)
    x = noise.sample(np.random.default_rng(0), 40_000, 2, decision_dt=0.04)
    assert x.shape == (40_000, 2)
    # ~4000 independent samples per column at a = 0.82: the std to ~1.2%, an autocorrelation to ~0.02.
    np.testing.assert_allclose(x.std(axis=0), 0.5, rtol=0.05)
    for lag in (1, 5, 10):
        expected = math.exp(-lag * 0.04 / 0.2)
        assert [autocorrelation(x[:, j], lag) for j in range(2)] == pytest.approx([expected] * 2, abs=0.04)
    assert noise.carry(0.04) == pytest.approx(math.exp(-0.2))


def test_white_noise_forgets_every_decision_and_is_what_a_plain_sigma_draws():
    white = CorrelatedNoise(std=0.3).sample(np.random.default_rng(1), 20_000, 1, decision_dt=0.01)
    assert abs(autocorrelation(white[:, 0], 1)) < 0.03
    # A number passed as action_noise keeps drawing what Generator.normal(0, sigma) draws (TD3's datasets).
    np.testing.assert_array_equal(white, np.random.default_rng(1).normal(0.0, 0.3, size=(20_000, 1)))


@pytest.mark.parametrize("bad", [dict(std=-0.1), dict(std=float("nan")), dict(std=0.1, correlation_s=-1.0)])
def test_bad_noise_is_refused_by_name(bad):
    with pytest.raises(ValueError, match="must be a finite number >= 0"):
        CorrelatedNoise(**bad)


@pytest.mark.parametrize("repeat", [1, 3])
def test_the_recorded_actions_are_the_policy_plus_the_noise_of_each_decision_held_and_clipped(repeat):
    env = make_env()
    noise = CorrelatedNoise(std=0.8, correlation_s=0.3)
    episode = record_episode(Still(), env, seed=2, action_seed=7, action_noise=noise, action_repeat=repeat)
    steps = len(episode)
    decisions = -(-steps // repeat)
    expected = noise.sample(np.random.default_rng(7), decisions, 1, decision_dt=0.05 * repeat)
    held = np.clip(np.repeat(expected, repeat, axis=0)[:steps], -1, 1).astype(np.float32)
    np.testing.assert_array_equal(episode.actions, held)
    assert (np.abs(episode.actions) == 1).any() and (np.abs(episode.actions) < 1).any()  # clipped, not only
    again = record_episode(Still(), env, seed=2, action_seed=7, action_noise=noise, action_repeat=repeat)
    np.testing.assert_array_equal(again.actions, episode.actions)
    env.close()


def test_correlated_noise_needs_the_envs_control_step():
    env = gym.make("MountainCarContinuous-v0")  # gym's classic control: no control_dt, no dt
    with pytest.raises(ValueError, match="needs the env's control step in s"):
        record_episode(Still(), env, seed=0, action_noise=CorrelatedNoise(0.1, correlation_s=0.1))
    env.close()
