import numpy as np
import pytest
import torch

from mbrl_gym.models import DynamicsEnsemble, ModelConfig
from mbrl_gym.models.data import Trajectories
from mbrl_gym.models.open_loop import open_loop_predictions, plot_open_loop


def zero_model(members=2, dt=0.02):
    """A network of zeros: it predicts no change."""
    model = DynamicsEnsemble(ModelConfig(hidden_sizes=(4,), activation="relu", n_members=members, dt=dt), 2, 1)
    with torch.no_grad():
        for p in model.parameters():
            p.zero_()
    return model


def constant_data(dt=0.01, steps=100, episodes=3):
    obs = [np.full((steps + 1, 2), 2.0 + i, np.float32) for i in range(episodes)]
    return Trajectories(obs, [np.zeros((steps, 1), np.float32) for _ in range(episodes)], dt)


def test_open_loop_of_a_constant_model_on_constant_data_is_exact(tmp_path):
    model = zero_model()
    data = constant_data()
    prediction = open_loop_predictions(model, data, horizon_s=0.2, n_starts=3, seed=1)
    assert prediction.real.shape == (3, 11, 2) and prediction.predicted.shape == (2, 3, 11, 2)
    np.testing.assert_allclose(prediction.predicted[0], prediction.real, atol=1e-6)
    assert prediction.normalised_mse(np.ones(2)) == pytest.approx(0.0, abs=1e-10)
    path = plot_open_loop(prediction, tmp_path / "open_loop.png", dims=[0, 1], labels=["a", "b"])
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_open_loop_follows_the_recorded_actions_and_subsamples():
    # Data: x_{t+1} = x_t + 0.01 * u_t. A model at 0.02 s that integrates the mean action exactly.
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (60, 1)).astype(np.float32)
    obs = np.concatenate([np.zeros((1, 1)), np.cumsum(0.01 * actions, axis=0)]).astype(np.float32)
    data = Trajectories([np.repeat(obs, 2, axis=1)], [actions], 0.01)
    model = zero_model(members=1, dt=0.02)
    with torch.no_grad():  # f = relu(u) - relu(-u) = u for both outputs (standardisers at identity)
        model.hidden[0].weight[0, 2, 0], model.hidden[0].weight[0, 2, 1] = 1.0, -1.0
        model.head.weight[0, 0, :], model.head.weight[0, 1, :] = 1.0, -1.0
    prediction = open_loop_predictions(model, data, horizon_s=0.2, n_starts=2)
    assert prediction.real.shape == (2, 11, 2)  # 0.2 s at the model's 0.02 s step
    np.testing.assert_allclose(prediction.predicted[0], prediction.real, atol=1e-5)


def test_bad_inputs_are_clear_errors(tmp_path):
    model = zero_model()
    with pytest.raises(ValueError, match="whole multiple"):
        open_loop_predictions(model, constant_data(dt=0.015))
    with pytest.raises(ValueError, match="holds 5"):
        open_loop_predictions(model, constant_data(steps=10), horizon_s=5)
    prediction = open_loop_predictions(model, constant_data(), horizon_s=0.1)
    with pytest.raises(ValueError, match="out of range"):
        plot_open_loop(prediction, tmp_path / "x.png", dims=[7])
