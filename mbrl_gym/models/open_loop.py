"""Open-loop check of a learned model: predicted vs recorded trajectories from dataset states.

From a recorded observation the model is rolled forward on the recorded actions, with no
corrections, and compared with what the real system did: the view behind the paper's
trajectory MSE, as numbers and as a plot of a few observation dimensions.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from mbrl_gym.common.plotting import pyplot, save_figure
from mbrl_gym.common.timesteps import multiple_of
from mbrl_gym.models.data import Trajectories
from mbrl_gym.models.ensemble import DynamicsEnsemble


@dataclass
class OpenLoopPrediction:
    """Recorded and predicted observations from ``n`` start states.

    Attributes:
        real: ``[n, T + 1, O]``, the recorded observations (index 0 is the start).
        predicted: ``[E, n, T + 1, O]``, every member's open-loop prediction from the same start.
        dt: seconds per step (the model's).
        starts: ``(episode, step)`` of each start in the trajectories given.
    """

    real: np.ndarray
    predicted: np.ndarray
    dt: float
    starts: list[tuple[int, int]]

    def normalised_mse(self, obs_var: np.ndarray) -> float:
        """MSE of the ensemble mean over the predicted steps, each dimension divided by its data variance."""
        error = (self.predicted.mean(0)[:, 1:] - self.real[:, 1:]) ** 2 / obs_var
        return float(error.mean())


def open_loop_predictions(
    model: DynamicsEnsemble,
    trajectories: Trajectories,
    horizon_s: float = 1.0,
    n_starts: int = 3,
    seed: int = 0,
) -> OpenLoopPrediction:
    """Roll ``model`` out open loop from ``n_starts`` random states of ``trajectories``.

    Args:
        model: the trained ensemble.
        trajectories: recorded episodes at the data's step (subsampled here to the model's).
        horizon_s: length of each prediction, seconds.
        n_starts: start states, drawn uniformly among those with ``horizon_s`` of data after them.
        seed: seeds the draw.
    """
    k = multiple_of(model.dt, trajectories.dt)
    if k is None:
        raise ValueError(f"model dt {model.dt} s is not a whole multiple of the data's step {trajectories.dt} s")
    if (trajectories.obs_dim, trajectories.action_dim) != (model.obs_dim, model.action_dim):
        raise ValueError(
            f"the model maps ({model.obs_dim} obs, {model.action_dim} actions) but the data has "
            f"({trajectories.obs_dim}, {trajectories.action_dim})"
        )
    data = trajectories.subsample(k)
    steps = max(1, round(horizon_s / model.dt))
    candidates = data.window_starts(steps)
    if len(candidates) == 0:
        raise ValueError(f"no episode holds {horizon_s} s ({steps} model steps) of data")
    rng = np.random.default_rng(seed)
    picked = rng.choice(len(candidates), size=min(n_starts, len(candidates)), replace=False)
    chosen = [(int(e), int(s)) for e, s in candidates[picked]]
    real = np.stack([data.observations[e][s : s + steps + 1] for e, s in chosen]).astype(np.float32)
    actions = np.stack([data.actions[e][s : s + steps] for e, s in chosen]).astype(np.float32)
    device = next(model.parameters()).device
    with torch.inference_mode():
        rollout = model.rollout(torch.from_numpy(real[:, 0]).to(device), torch.from_numpy(actions).to(device))
    start = np.broadcast_to(real[None, :, :1], (model.n_members, *real[:, :1].shape))
    predicted = np.concatenate([start, rollout.cpu().numpy()], axis=2)
    return OpenLoopPrediction(real, predicted, model.dt, chosen)


def plot_open_loop(
    prediction: OpenLoopPrediction,
    path: str | Path,
    dims: list[int] | None = None,
    labels: list[str] | None = None,
    title: str = "",
) -> Path:
    """A grid (start states x dimensions) of recorded (black) vs predicted (one line per member,
    ensemble mean dashed) observations, written atomically as PNG."""
    plt = pyplot()

    n_obs = prediction.real.shape[-1]
    dims = list(range(min(n_obs, 4))) if dims is None else dims
    if any(not 0 <= d < n_obs for d in dims):
        raise ValueError(f"dims {dims} out of range for {n_obs}-dimensional observations")
    labels = labels or [f"obs[{d}]" for d in dims]
    n_rows = prediction.real.shape[0]
    time_s = np.arange(prediction.real.shape[1]) * prediction.dt
    fig, axes = plt.subplots(n_rows, len(dims), figsize=(3.0 * len(dims), 2.2 * n_rows), squeeze=False)
    for row in range(n_rows):
        for col, (d, label) in enumerate(zip(dims, labels, strict=True)):
            ax = axes[row, col]
            for member in prediction.predicted[:, row, :, d]:
                ax.plot(time_s, member, color="tab:blue", alpha=0.35, lw=0.9)
            ax.plot(time_s, prediction.predicted[:, row, :, d].mean(0), "--", color="tab:blue", lw=1.2)
            ax.plot(time_s, prediction.real[row, :, d], color="k", lw=1.4)
            if row == 0:
                ax.set_title(label, fontsize=9)
            if row == n_rows - 1:
                ax.set_xlabel("time [s]")
    fig.suptitle(title or "open loop: recorded (black) vs predicted (blue: members, dashed: mean)", fontsize=10)
    fig.tight_layout()
    return save_figure(fig, path, dpi=100)
