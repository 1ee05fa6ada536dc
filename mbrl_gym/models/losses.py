"""Training losses (the paper's section 3, 4.2 and 4.3), on member-stacked batches ``[E, N, ...]``."""

from __future__ import annotations

import math

import torch

from mbrl_gym.models.ensemble import DynamicsEnsemble


def multi_step_loss(
    model: DynamicsEnsemble,
    obs: torch.Tensor,
    actions: torch.Tensor,
    horizon: int,
    input_noise: float = 0.0,
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """Normalised MSE of an H-step open-loop prediction from the true first observation.

    ``obs`` ``[E, N, >= H+1, O]`` and ``actions`` ``[E, N, >= H, A]`` are recorded windows. The
    prediction x^_{i+1} = x^_i + dt f(x^_i + noise, u_i), x^_0 = x_0, is compared with x_{i+1}
    at every step, each squared error weighted by the inverse data variance; the result is the
    mean over steps, windows and dimensions, summed over members (so every member's gradient is
    its own loss's). H = 1 is the 1-step normalised MSE.
    """
    prediction = obs[:, :, 0]
    total = obs.new_zeros(())
    for i in range(horizon):
        prediction = model.step(model.input_noise(prediction, input_noise, generator), actions[:, :, i])
        error = (obs[:, :, i + 1] - prediction) ** 2 / model.obs_var
        total = total + error.mean(dim=(1, 2)).sum()
    return total / horizon


def gaussian_nll(
    model: DynamicsEnsemble,
    obs: torch.Tensor,
    actions: torch.Tensor,
    next_obs: torch.Tensor,
    input_noise: float = 0.0,
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """Negative 1-step log-likelihood of the standardised rate (x_{t+1} - x_t) / dt under the
    stochastic model's diagonal Gaussian, per dimension, averaged, summed over members."""
    mean, std = model(model.input_noise(obs, input_noise, generator), actions)
    if std is None:
        raise ValueError("gaussian_nll needs a stochastic model")
    target = model.target_norm.normalize((next_obs - obs) / model.dt)
    nll = 0.5 * ((target - mean) / std) ** 2 + torch.log(std) + 0.5 * math.log(2 * math.pi)
    return nll.mean(dim=(1, 2)).sum()
