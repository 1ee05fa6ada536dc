"""Fit a dynamics ensemble to trajectories: bootstrapped minibatches, multi-step or likelihood
loss, validation on held-out episodes, best checkpoint, TensorBoard, resumable."""

from __future__ import annotations

import io
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from mbrl_gym.common.device import resolve_device
from mbrl_gym.common.io import atomic_write_bytes, atomic_write_json, make_out_dir
from mbrl_gym.common.timesteps import multiple_of
from mbrl_gym.models.checkpoint import load_torch_file, save_model
from mbrl_gym.models.config import ModelConfig, TrainingConfig
from mbrl_gym.models.data import Trajectories
from mbrl_gym.models.ensemble import DynamicsEnsemble
from mbrl_gym.models.losses import gaussian_nll, multi_step_loss
from mbrl_gym.models.metrics import log_likelihood, trajectory_mse


class TrainingDivergedError(RuntimeError):
    """The loss became NaN or infinite; the last good checkpoint is kept."""


class WindowSampler:
    """Draws contiguous windows from episodes stored as one flat array (no per-window copies kept)."""

    def __init__(self, trajectories: Trajectories, length: int, device: torch.device):
        obs, act, starts = [], [], []
        offset_obs = offset_act = 0
        for o, a in zip(trajectories.observations, trajectories.actions, strict=True):
            n = len(a) - length + 1
            if n > 0:
                # A window starting at step s reads observations s..s+length and actions s..s+length-1.
                starts.append(np.stack([offset_obs + np.arange(n), offset_act + np.arange(n)], axis=1))
            obs.append(o)
            act.append(a)
            offset_obs += len(o)
            offset_act += len(a)
        if not starts:
            raise ValueError(f"no training episode is {length} model steps long")
        self.obs = torch.from_numpy(np.concatenate(obs)).float().to(device)
        self.act = torch.from_numpy(np.concatenate(act)).float().to(device)
        self.starts = torch.from_numpy(np.concatenate(starts)).to(device)
        self.length = length
        self.steps_obs = torch.arange(length + 1, device=device)
        self.steps_act = torch.arange(length, device=device)

    def __len__(self) -> int:
        return len(self.starts)

    def sample(self, n_members: int, batch: int, horizon: int, generator: torch.Generator):
        """Windows ``[E, batch, horizon + 1, O]`` / ``[E, batch, horizon, A]``, drawn with replacement
        independently per member (bootstrapped minibatches)."""
        pick = torch.randint(len(self.starts), (n_members, batch), generator=generator, device=self.starts.device)
        start = self.starts[pick]  # [E, batch, 2]
        obs = self.obs[start[..., 0, None] + self.steps_obs[: horizon + 1]]
        act = self.act[start[..., 1, None] + self.steps_act[:horizon]]
        return obs, act


@dataclass
class FitResult:
    """What training produced.

    Attributes:
        model: the best ensemble (lowest test trajectory MSE of the ensemble mean).
        best_update: the update it was taken at.
        history: one dict of metrics per validation.
        samples_per_s: training throughput (windows x members per second of update time).
    """

    model: DynamicsEnsemble
    best_update: int
    history: list[dict[str, Any]] = field(default_factory=list)
    samples_per_s: float = float("nan")

    @property
    def best(self) -> dict[str, Any]:
        """The metrics of the validation the model was taken at (the last one where none is marked)."""
        return next((row for row in self.history if row["update"] == self.best_update), self.final)

    @property
    def final(self) -> dict[str, Any]:
        """The metrics of the last validation."""
        if not self.history:
            raise ValueError("this training ran no validation")
        return self.history[-1]


def evaluate_model(
    model: DynamicsEnsemble, test: Trajectories, trajectory_horizon_s: float, max_windows: int = 2000, seed: int = 0
) -> dict[str, Any]:
    """The test metrics: normalised 1-step MSE and 0.5 s trajectory MSE (per member and ensemble),
    and the log-likelihood for stochastic models."""
    model.eval()
    device = next(model.parameters()).device
    one_obs, one_act = test.windows(1, max_windows=max_windows * 5, seed=seed)
    # Short test episodes (early in online learning) cap the trajectory length.
    steps = min(max(1, round(trajectory_horizon_s / test.dt)), max(len(a) for a in test.actions))
    traj_obs, traj_act = test.windows(steps, max_windows=max_windows, seed=seed)
    one = trajectory_mse(model, one_obs.to(device), one_act.to(device))
    traj = trajectory_mse(model, traj_obs.to(device), traj_act.to(device))
    metrics: dict[str, Any] = {
        "one_step_mse": one["ensemble"],
        "one_step_mse_members": one["members"],
        "trajectory_mse": traj["ensemble"],
        "trajectory_mse_members": traj["members"],
        "trajectory_steps": steps,
    }
    if model.stochastic:
        metrics["log_likelihood"] = log_likelihood(
            model, one_obs[:, 0].to(device), one_act[:, 0].to(device), one_obs[:, 1].to(device)
        )
    model.train()
    return metrics


def train_model(
    train: Trajectories,
    test: Trajectories,
    model_config: ModelConfig,
    training: TrainingConfig,
    out_dir: str | Path | None = None,
    meta: dict[str, Any] | None = None,
    progress: bool = True,
    sampler: Any | None = None,
) -> FitResult:
    """Fit an ensemble on ``train`` and keep the version best on ``test``.

    The data are subsampled to the model's step (``model_config.dt``, a whole multiple of the
    data's). With ``out_dir``: ``model.pt`` (+ ``.json``) is the best model so far, written at
    every validation; ``training_state.pt`` lets a killed run resume from its last validation;
    ``metrics.json`` holds the history and ``tensorboard/`` the curves.

    ``sampler`` replaces the training windows drawn from ``train``: any object with
    ``WindowSampler.sample``'s signature (e.g. ``mbrl_gym.integrations.torchrl.ReplayBufferSampler``),
    drawing at the model's step. ``train`` still gives the data statistics, dt and sizes.
    """
    k = multiple_of(model_config.dt, train.dt)
    if k is None:
        raise ValueError(f"model dt {model_config.dt} s is not a whole multiple of the data's step {train.dt} s")
    if (train.obs_dim, train.action_dim) != (test.obs_dim, test.action_dim):
        raise ValueError("train and test data have different observation or action sizes")
    train_k, test_k = train.subsample(k), test.subsample(k)
    device = resolve_device(training.device, "TrainingConfig.device")
    torch.manual_seed(training.seed)
    generator = torch.Generator(device=device).manual_seed(training.seed)

    model = DynamicsEnsemble(model_config, train.obs_dim, train.action_dim)
    model.fit_statistics(*train_k.transitions())
    model.to(device).train()
    optimizer = torch.optim.Adam(model.parameters(), lr=training.learning_rate, weight_decay=training.weight_decay)
    if sampler is None:
        sampler = WindowSampler(train_k, training.multi_step_horizon, device)
    elif getattr(sampler, "dt", None) is not None and multiple_of(sampler.dt, model_config.dt) != 1:
        raise ValueError(f"the sampler's data step {sampler.dt} s differs from the model's dt {model_config.dt} s")
    meta = {**(meta or {}), "data_dt": train.dt, "action_substeps": k}

    # Everything above checks the inputs; only now does anything touch the disk.
    out = make_out_dir(out_dir) if out_dir is not None else None
    state_path = out / "training_state.pt" if out else None
    update, best_metric, best_update, history = 0, math.inf, 0, []
    configs = {"model": model_config.to_dict(), "training": training.to_dict()}
    if state_path is not None and state_path.exists():
        start_over = "delete it to start this training over (model.pt is replaced at the first validation)"
        state = load_torch_file(state_path, device, "not a readable training state", start_over)
        if not isinstance(state, dict) or "configs" not in state:
            raise ValueError(f"{state_path} is not an mbrl_gym training state; {start_over}")
        if state["configs"] != configs:
            raise ValueError(f"{out} holds a training run with another configuration; use a new folder")
        model.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        generator.set_state(state["generator"].to(generator.device) if device.type == "cuda" else state["generator"])
        update, best_metric, best_update, history = (
            state["update"],
            state["best"],
            state["best_update"],
            state["history"],
        )

    writer = None
    if out is not None:
        from torch.utils.tensorboard import SummaryWriter

        writer = SummaryWriter(str(out / "tensorboard"))
    bar = None
    if progress and update < training.n_updates:
        from tqdm.auto import tqdm

        bar = tqdm(
            total=training.n_updates,
            initial=update,
            desc=f"training {model_config.kind} ensemble",
            unit="update",
            mininterval=2,
        )

    best_state = {k_: v.detach().clone() for k_, v in model.state_dict().items()}
    if update > 0 and out is not None and (out / "model.pt").exists():  # resumed: the best so far is on disk
        from mbrl_gym.models.checkpoint import load_model

        start_over = f"delete it and {state_path.name} to start this training over"
        best_state = load_model(out / "model.pt", device, remedy=start_over)[0].state_dict()
    train_time, trained = 0.0, 0
    running = []
    while update < training.n_updates:
        started = time.perf_counter()
        horizon = training.horizon_at(update)
        obs, act = sampler.sample(model.n_members, training.batch_size, horizon, generator)
        if model.stochastic:
            loss = gaussian_nll(model, obs[:, :, 0], act[:, :, 0], obs[:, :, 1], training.input_noise, generator)
        else:
            loss = multi_step_loss(model, obs, act, horizon, training.input_noise, generator)
        if not torch.isfinite(loss):
            raise TrainingDivergedError(
                f"training diverged at update {update} (loss {float(loss.detach())})"
                + (f"; the last good model is kept at {out / 'model.pt'}" if out else "")
            )
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if training.grad_clip > 0:
            torch.nn.utils.clip_grad_norm_(model.parameters(), training.grad_clip)
        optimizer.step()
        train_time += time.perf_counter() - started
        trained += model.n_members * training.batch_size
        running.append(loss.item())
        update += 1
        if bar is not None:
            bar.update(1)
        if update % training.eval_every == 0 or update == training.n_updates:
            metrics = evaluate_model(model, test_k, training.trajectory_horizon_s, seed=training.seed)
            metrics.update(update=update, train_loss=float(np.mean(running)), horizon=horizon)
            running = []
            history.append(metrics)
            if writer is not None:
                for name in ("train_loss", "one_step_mse", "trajectory_mse", "log_likelihood", "horizon"):
                    if name in metrics:
                        writer.add_scalar(f"model/{name}", metrics[name], update)
            if metrics["trajectory_mse"] < best_metric:
                best_metric, best_update = metrics["trajectory_mse"], update
                best_state = {k_: v.detach().clone() for k_, v in model.state_dict().items()}
                if out is not None:
                    best = DynamicsEnsemble(model_config, model.obs_dim, model.action_dim)
                    best.load_state_dict(best_state)
                    save_model(best, out / "model.pt", {**meta, "update": update, "metrics": metrics})
            if bar is not None:
                bar.set_postfix(traj_mse=f"{metrics['trajectory_mse']:.4g}", best=f"{best_metric:.4g}")
            if state_path is not None:
                buffer = io.BytesIO()
                torch.save(
                    {
                        "configs": configs,
                        "model": model.state_dict(),
                        "optimizer": optimizer.state_dict(),
                        "generator": generator.get_state(),
                        "update": update,
                        "best": best_metric,
                        "best_update": best_update,
                        "history": history,
                    },
                    buffer,
                )
                atomic_write_bytes(state_path, buffer.getvalue())
                atomic_write_json(out / "metrics.json", {"best_update": best_update, "history": history})
    if bar is not None:
        bar.close()
    if writer is not None:
        writer.close()
    model.load_state_dict(best_state)
    model.eval()
    return FitResult(model, best_update, history, trained / train_time if train_time > 0 else float("nan"))
