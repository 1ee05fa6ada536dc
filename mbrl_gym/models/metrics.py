"""Test metrics: normalised 1-step MSE, the paper's normalised MSE of 0.5 s open-loop trajectories,
and the stochastic model's log-likelihood; per member and for the ensemble mean."""

from __future__ import annotations

import math

import torch

from mbrl_gym.models.ensemble import DynamicsEnsemble


@torch.inference_mode()
def trajectory_mse(
    model: DynamicsEnsemble, obs: torch.Tensor, actions: torch.Tensor, chunk: int = 4096
) -> dict[str, list[float] | float]:
    """Normalised MSE of open-loop predictions over windows ``obs`` ``[N, L+1, O]``, ``actions`` ``[N, L, A]``.

    Every member predicts from each window's first observation with the recorded actions (mean
    predictions, no sampled noise); errors are weighted by the inverse data variance and averaged
    over steps, windows and dimensions. ``ensemble`` scores the members' mean prediction, and ``dims`` its
    error per observation dimension (their mean is ``ensemble``): where a model goes wrong, say the contact
    sensors rather than the velocity the reward reads.
    """
    per_member = torch.zeros(model.n_members, dtype=torch.float64)
    dims = torch.zeros(model.obs_dim, dtype=torch.float64)
    count = 0
    for start in range(0, len(obs), chunk):
        o, a = obs[start : start + chunk], actions[start : start + chunk]
        prediction = model.rollout(o[:, 0], a)  # [E, n, L, O]
        target = o[:, 1:]
        error = (prediction - target) ** 2 / model.obs_var
        per_member += error.mean(dim=(2, 3)).sum(dim=1).double()
        dims += ((prediction.mean(0) - target) ** 2 / model.obs_var).mean(dim=1).sum(dim=0).double()
        count += len(o)
    per_member /= max(1, count)
    dims /= max(1, count)
    return {"members": per_member.tolist(), "ensemble": float(dims.mean()), "dims": dims.tolist()}


@torch.inference_mode()
def log_likelihood(model: DynamicsEnsemble, obs: torch.Tensor, actions: torch.Tensor, next_obs: torch.Tensor) -> float:
    """Mean 1-step log-likelihood per dimension of the standardised rate, averaged over members."""
    mean, std = model(obs.expand(model.n_members, *obs.shape), actions.expand(model.n_members, *actions.shape))
    if std is None:
        return float("nan")
    target = model.target_norm.normalize((next_obs - obs) / model.dt)
    ll = -0.5 * ((target - mean) / std) ** 2 - torch.log(std) - 0.5 * math.log(2 * math.pi)
    return float(ll.mean())
