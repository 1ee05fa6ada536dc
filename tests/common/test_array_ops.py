import numpy as np
import pytest
import torch
from dm_control.utils import rewards as dm_rewards

from mbrl_gym.common.array_ops import amin, is_tensor, namespace, norm, tolerance

SIGMOIDS = ["gaussian", "hyperbolic", "long_tail", "reciprocal", "cosine", "linear", "quadratic", "tanh_squared"]


@pytest.mark.parametrize("sigmoid", SIGMOIDS)
@pytest.mark.parametrize("bounds", [(0.0, 0.0), (-0.5, 1.0), (1.2, float("inf")), (-float("inf"), -15.0)])
def test_tolerance_matches_dm_control_on_numpy_and_torch(sigmoid, bounds):
    rng = np.random.default_rng(0)
    x = rng.normal(0, 3, size=(64, 3))
    for margin, value_at_margin in [(0.0, 0.1), (2.0, 0.1), (0.7, 0.5)]:
        expected = dm_rewards.tolerance(x, bounds, margin, sigmoid, value_at_margin)
        got = tolerance(x, bounds, margin, sigmoid, value_at_margin)
        np.testing.assert_allclose(got, expected, rtol=0, atol=1e-12)
        got_t = tolerance(torch.from_numpy(x), bounds, margin, sigmoid, value_at_margin)
        assert is_tensor(got_t) and got_t.shape == (64, 3)
        np.testing.assert_allclose(got_t.numpy(), expected, rtol=0, atol=1e-12)


def test_tolerance_rejects_bad_arguments():
    with pytest.raises(ValueError, match="low <= high"):
        tolerance(np.zeros(3), bounds=(1.0, 0.0))
    with pytest.raises(ValueError, match="margin"):
        tolerance(np.zeros(3), margin=-1.0)
    with pytest.raises(ValueError, match="unknown sigmoid"):
        tolerance(np.ones(3), margin=1.0, sigmoid="nope")
    with pytest.raises(ValueError, match="value_at_margin"):
        tolerance(np.ones(3), margin=1.0, sigmoid="gaussian", value_at_margin=0.0)


def test_helpers_dispatch_on_array_kind():
    x = np.array([[3.0, 4.0], [1.0, -2.0]])
    assert namespace(x) is np and namespace(torch.from_numpy(x)) is torch
    np.testing.assert_allclose(norm(x), [5.0, np.sqrt(5.0)])
    np.testing.assert_allclose(norm(torch.from_numpy(x)).numpy(), [5.0, np.sqrt(5.0)])
    np.testing.assert_allclose(amin(x), [3.0, -2.0])
    np.testing.assert_allclose(amin(torch.from_numpy(x)).numpy(), [3.0, -2.0])
