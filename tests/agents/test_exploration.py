"""The actions before there is a model: uniform, or colored noise along the episode."""

import numpy as np

from mbrl_gym.agents.exploration import ColoredNoisePolicy, UniformRandomPolicy


def test_colored_noise_policy_sweeps_within_the_bounds_with_a_uniform_draws_variance():
    low, high = np.array([-1.0, -3.0], np.float32), np.array([1.0, 1.0], np.float32)
    policy = ColoredNoisePolicy(low, high, beta=2.0, block_steps=200, seed=0)
    actions = np.stack([policy.predict(np.zeros(5))[0] for _ in range(200 * 40)])  # 40 blocks
    assert actions.dtype == np.float32 and actions.shape == (8000, 2)
    assert (actions >= low).all() and (actions <= high).all()
    unit = (actions - (low + high) / 2) / ((high - low) / 2)  # in [-1, 1]
    # A uniform draw in [-1, 1] has variance 1/3; clipping the tails takes a little off it.
    assert 0.25 < unit.var(axis=0).min() and unit.var(axis=0).max() < 1 / 3 + 0.02
    lag1 = [np.corrcoef(unit[:-1, i], unit[1:, i])[0, 1] for i in range(2)]
    assert min(lag1) > 0.9  # sweeps, where white noise has no correlation from step to step
    again = ColoredNoisePolicy(low, high, beta=2.0, block_steps=200, seed=0)
    np.testing.assert_array_equal(np.stack([again.predict(None)[0] for _ in range(8000)]), actions)


def test_uniform_policy_draws_within_the_bounds_for_one_or_many_observations():
    low, high = np.array([-1.0, 0.0], np.float32), np.array([1.0, 2.0], np.float32)
    one, _ = UniformRandomPolicy(low, high, seed=0).predict(np.zeros(5))
    many, _ = UniformRandomPolicy(low, high, seed=0).predict(np.zeros((300, 5)))
    assert one.shape == (2,) and many.shape == (300, 2) and many.dtype == np.float32
    assert (many >= low).all() and (many <= high).all() and np.allclose(many.mean(axis=0), [0.0, 1.0], atol=0.1)
    np.testing.assert_array_equal(UniformRandomPolicy(low, high, seed=0).predict(np.zeros(5))[0], one)
