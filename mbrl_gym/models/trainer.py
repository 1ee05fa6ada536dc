"""Fit a dynamics ensemble to trajectories: bootstrapped minibatches, multi-step or likelihood
loss, validation on held-out episodes, best checkpoint, TensorBoard, resumable.

``Trainer`` holds one training run; its hooks are the loss (``_loss``), the validation
(``_validate``) and the checkpoints (``_save_checkpoint`` / ``_resume``). ``train_model`` builds one
and runs it.
"""

from __future__ import annotations

import io
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from mbrl_gym.common.device import resolve_device
from mbrl_gym.common.io import atomic_write_bytes, atomic_write_json, make_out_dir
from mbrl_gym.common.run_folder import RunFolder, comparable, config_differences
from mbrl_gym.common.timesteps import multiple_of
from mbrl_gym.models.checkpoint import load_model, load_torch_file, save_model
from mbrl_gym.models.config import ModelConfig, TrainingConfig
from mbrl_gym.models.data import Trajectories, WindowSampler, WindowSource, checked_shares
from mbrl_gym.models.ensemble import DynamicsEnsemble
from mbrl_gym.models.losses import gaussian_nll, multi_step_loss
from mbrl_gym.models.metrics import log_likelihood, trajectory_mse
from mbrl_gym.models.precision import autocast, resolve_precision

__all__ = [
    "FitResult",
    "Trainer",
    "TrainingDivergedError",
    "WindowSampler",
    "evaluate_model",
    "train_model",
    "weighted_metrics",
]

STATE_FILE = "training_state.pt"
BEST_FILE = "model.pt"
METRICS_FILE = "metrics.json"
# Training fields added after states were first written, with the value those states ran with.
_ADDED_FIELDS = {"precision": "fp32", "fused_update": False, "patience": None}
LOGGED = ("train_loss", "one_step_mse", "trajectory_mse", "log_likelihood", "horizon")


class TrainingDivergedError(RuntimeError):
    """The loss became NaN or infinite; the last good checkpoint is kept."""


@dataclass
class FitResult:
    """What training produced.

    Attributes:
        model: the kept ensemble: the best (lowest test trajectory MSE of the ensemble mean), or the
            final weights with ``TrainingConfig.keep="last"``.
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
    """The test metrics: normalised 1-step MSE and 0.5 s trajectory MSE (per member and ensemble, the
    latter also per observation dimension), and the log-likelihood for stochastic models."""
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
        "trajectory_mse_dims": traj["dims"],
        "trajectory_steps": steps,
    }
    if model.stochastic:
        metrics["log_likelihood"] = log_likelihood(
            model, one_obs[:, 0].to(device), one_act[:, 0].to(device), one_obs[:, 1].to(device)
        )
    model.train()
    return metrics


def weighted_metrics(parts: Sequence[tuple[dict[str, Any], float]]) -> dict[str, Any]:
    """The weighted mean of ``evaluate_model`` results (weights summing to 1): every error and likelihood,
    the per-member and per-dimension lists entry by entry; ``trajectory_steps`` the shortest (each set caps its
    own by its episodes' lengths)."""
    first = parts[0][0]
    mixed: dict[str, Any] = {}
    for key, value in first.items():
        if key == "trajectory_steps":
            mixed[key] = min(int(metrics[key]) for metrics, _ in parts)
        elif isinstance(value, list):
            mixed[key] = [float(sum(w * metrics[key][i] for metrics, w in parts)) for i in range(len(value))]
        else:
            mixed[key] = float(sum(w * metrics[key] for metrics, w in parts))
    return mixed


class Trainer:
    """One training run of an ensemble: built from the data and configs (every check, nothing on disk),
    then ``fit(out_dir)``.

    The data are subsampled to the model's step (``model_config.dt``, a whole multiple of the
    data's). With ``out_dir``: ``model.pt`` (+ ``.json``) is the best model so far, written at every
    validation that improves the test trajectory MSE; ``training_state.pt`` lets a killed run resume
    from its last validation (to the result of an uninterrupted run); ``metrics.json`` holds the
    history and ``tensorboard/`` the curves.

    Args:
        train: training episodes at the data's step (they give the data statistics, dt and sizes).
        test: held-out episodes for validation, same step and sizes.
        model_config: the ensemble.
        training: the optimisation, validation and seed settings.
        sampler: the training windows (any ``WindowSource``, at the model's step); default a
            ``WindowSampler`` over ``train``.
        test_shares: validate on each of these held-out sets, the metrics their weighted mean (weights
            summing to 1), instead of on ``test`` pooled: with a ``MixedWindowSampler`` that gives each
            data source a share of every batch, the same shares, so that the model kept is the one best on
            the mixture it is trained for (pooled, a large dataset's test windows outvote a small source's).
            ``test`` still gives the sizes checked.
        warm_start: a trained ensemble of the same configuration and sizes to continue from (an agent
            retraining on its growing data): its weights, with the statistics of ``train`` taken over
            by ``DynamicsEnsemble.refit_statistics`` (the same predictions). It is validated before
            the first update, so the result is never worse on ``test`` than where it started.
    """

    def __init__(
        self,
        train: Trajectories,
        test: Trajectories,
        model_config: ModelConfig,
        training: TrainingConfig,
        sampler: WindowSource | None = None,
        warm_start: DynamicsEnsemble | None = None,
        test_shares: Sequence[tuple[Trajectories, float]] | None = None,
    ):
        k = multiple_of(model_config.dt, train.dt)
        if k is None:
            raise ValueError(f"model dt {model_config.dt} s is not a whole multiple of the data's step {train.dt} s")
        if (train.obs_dim, train.action_dim) != (test.obs_dim, test.action_dim):
            raise ValueError("train and test data have different observation or action sizes")
        self.model_config, self.training = model_config, training
        train_k, self.test = train.subsample(k), test.subsample(k)
        self.test_shares: list[tuple[Trajectories, float]] | None = None
        if test_shares is not None:
            checked_shares([w for _, w in test_shares], "test_shares' weights")
            for part, _ in test_shares:
                if (part.obs_dim, part.action_dim) != (train.obs_dim, train.action_dim):
                    raise ValueError("a test_shares set has other observation or action sizes than the training data")
            self.test_shares = [(part.subsample(k), float(w)) for part, w in test_shares]
        self.device = resolve_device(training.device, "TrainingConfig.device")
        # The order of these draws (global seed, generator, weight init) is part of the reproducible result.
        torch.manual_seed(training.seed)
        self.generator = torch.Generator(device=self.device).manual_seed(training.seed)
        self.model = DynamicsEnsemble(model_config, train.obs_dim, train.action_dim)
        self.warm_started = warm_start is not None
        if warm_start is None:
            self.model.fit_statistics(*train_k.transitions())
        else:
            if warm_start.config != model_config or (warm_start.obs_dim, warm_start.action_dim) != (
                train.obs_dim,
                train.action_dim,
            ):
                raise ValueError(
                    f"warm_start is a {warm_start.config} ensemble over ({warm_start.obs_dim}, "
                    f"{warm_start.action_dim}); this training builds a {model_config} one over ({train.obs_dim}, "
                    f"{train.action_dim}): warm-start from a model of the same configuration and task"
                )
            self.model.load_state_dict(warm_start.state_dict())
            self.model.refit_statistics(*train_k.transitions())
        self.model.to(self.device).train()
        # With weight averaging the averaged copy is what is validated, kept and returned; it starts where the
        # model does (a warm start's weights, or the initialisation).
        self.averaged: DynamicsEnsemble | None = None
        if training.weight_averaging > 0:
            self.averaged = DynamicsEnsemble(model_config, train.obs_dim, train.action_dim).to(self.device)
            self.averaged.load_state_dict(self.model.state_dict())
            self.averaged.eval()
        # Resolved once here and kept in the training state, so a resumed "auto" run keeps its arithmetic.
        self.precision = resolve_precision(training.precision, self.device, model_config.hidden_sizes)
        self.optimizer = torch.optim.Adam(
            self.model.parameters(),
            lr=training.learning_rate,
            weight_decay=training.weight_decay,
            fused=True if training.fused_update else None,  # None: torch's default (a loop on CPU)
        )
        if sampler is None:
            sampler = WindowSampler(train_k, training.multi_step_horizon, self.device)
        else:
            data_dt = getattr(sampler, "dt", None)  # optional in WindowSource: only a source that knows it says
            if data_dt is not None and multiple_of(data_dt, model_config.dt) != 1:
                raise ValueError(f"the sampler's data step {data_dt} s differs from the model's dt {model_config.dt} s")
        self.sampler: WindowSource = sampler
        self.data_dt, self.action_substeps = train.dt, k
        self.out_dir: Path | None = None
        self.meta: dict[str, Any] = {}
        self.progress = False
        self.configs = {"model": model_config.to_dict(), "training": training.to_dict()}
        self.update, self.best_metric, self.best_update = 0, math.inf, 0
        self.history: list[dict[str, Any]] = []
        self.best_state = self._state_copy()

    # -- the run ---------------------------------------------------------------------------------

    def fit(
        self, out_dir: str | Path | None = None, meta: dict[str, Any] | None = None, progress: bool = True
    ) -> FitResult:
        """Train to ``training.n_updates`` (resuming a killed run in ``out_dir``, or taking a finished one
        further where only ``n_updates`` grew: the same final weights as one run of that length; a last
        validation off the ``eval_every`` grid stays in the history); the best model.

        Args:
            out_dir: where checkpoints and logs go; None keeps everything in memory.
            meta: what ``save_model`` records with the model (task, dataset, ...); the data's step,
                the action substeps and the training config are added.
            progress: show a tqdm bar.

        Raises:
            TrainingDivergedError: the loss became NaN or infinite (the last good ``model.pt`` stays).
            ValueError: ``out_dir`` holds another configuration's run or an unreadable state.
        """
        # The training config goes with the model, so a model folder says how it was made (not only its state file).
        self.meta = {
            **(meta or {}),
            "data_dt": self.data_dt,
            "action_substeps": self.action_substeps,
            "training_config": self.configs["training"],
        }
        self.progress = progress
        if out_dir is None:
            return self._fit()
        # Everything in __init__ checks the inputs; only now does anything touch the disk. One process per
        # folder: a second would resume from the first's checkpoints and overwrite them with its own.
        self.out_dir = make_out_dir(out_dir)
        with RunFolder(self.out_dir, "training run").lock():
            self._resume(self.out_dir)
            return self._fit()

    def _fit(self) -> FitResult:
        writer, bar = self._open_logs()
        train_time, trained, running = 0.0, 0, []
        try:
            if self.warm_started and not self.history:  # the starting point is the one to beat
                metrics = self._validate(0)
                metrics.update(update=0, horizon=self.training.horizon_at(0))  # no loss: nothing trained yet
                self._record(metrics, writer, bar)
            while self.update < self.training.n_updates and not self._out_of_patience():
                started = time.perf_counter()
                horizon = self.training.horizon_at(self.update)
                loss = self._step(horizon)
                train_time += time.perf_counter() - started
                trained += self.model.n_members * self.training.batch_size
                running.append(loss)
                self.update += 1
                if bar is not None:
                    bar.update(1)
                if self.update % self.training.eval_every == 0 or self.update == self.training.n_updates:
                    metrics = self._validate(self.update)
                    metrics.update(update=self.update, train_loss=float(np.mean(running)), horizon=horizon)
                    running = []
                    self._record(metrics, writer, bar)
        finally:
            if bar is not None:
                bar.close()
            if writer is not None:
                writer.close()
        self.model.load_state_dict(self.best_state)
        self.model.eval()
        speed = trained / train_time if train_time > 0 else float("nan")
        return FitResult(self.model, self.best_update, self.history, speed)

    def _out_of_patience(self) -> bool:
        """Whether the last ``training.patience`` validations all failed to beat the best."""
        patience = self.training.patience
        if patience is None or not self.history:
            return False
        return self.history[-1]["update"] - self.best_update >= patience * self.training.eval_every

    def _step(self, horizon: int) -> float:
        """One optimiser update on freshly drawn windows; its loss."""
        obs, act = self.sampler.sample(self.model.n_members, self.training.batch_size, horizon, self.generator)
        with autocast(self.device, self.precision):
            loss = self._loss(obs, act, horizon).float()  # the loss (and its gradient's start) stays fp32
        if not torch.isfinite(loss):
            kept = f"; the last good model is kept at {self.out_dir / BEST_FILE}" if self.out_dir else ""
            raise TrainingDivergedError(
                f"training diverged at update {self.update} (loss {float(loss.detach())}){kept}"
            )
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if self.training.grad_clip > 0:
            torch.nn.utils.clip_grad_norm_(self.model.parameters(), self.training.grad_clip)
        if self.training.warmup_updates:
            for group in self.optimizer.param_groups:
                group["lr"] = self.training.learning_rate_at(self.update)
        self.optimizer.step()
        if self.averaged is not None:
            with torch.no_grad():
                for average, weight in zip(self.averaged.parameters(), self.model.parameters(), strict=True):
                    average.lerp_(weight, 1.0 - self.training.weight_averaging)
        return loss.item()

    # -- hooks -----------------------------------------------------------------------------------

    def _loss(self, obs: torch.Tensor, act: torch.Tensor, horizon: int) -> torch.Tensor:
        """The training loss of windows ``obs`` ``[E, B, H + 1, O]``, ``act`` ``[E, B, H, A]``: the 1-step
        Gaussian NLL for a stochastic model, the H-step normalised MSE for a deterministic one."""
        noise = self.training.input_noise
        if self.model.stochastic:
            return gaussian_nll(self.model, obs[:, :, 0], act[:, :, 0], obs[:, :, 1], noise, self.generator)
        return multi_step_loss(self.model, obs, act, horizon, noise, self.generator)

    def _validate(self, update: int) -> dict[str, Any]:
        """The test metrics after ``update`` updates (``evaluate_model`` on the held-out episodes, or the
        weighted mean over ``test_shares``)."""
        horizon_s, seed, model = self.training.trajectory_horizon_s, self.training.seed, self._kept_model()
        if self.test_shares is None:
            return evaluate_model(model, self.test, horizon_s, seed=seed)
        return weighted_metrics(
            [(evaluate_model(model, part, horizon_s, seed=seed), w) for part, w in self.test_shares]
        )

    def _save_checkpoint(self, out: Path, metrics: dict[str, Any], improved: bool) -> None:
        """After a validation: the best model where it improved, then the resumable state and the history."""
        if improved:
            best = DynamicsEnsemble(self.model_config, self.model.obs_dim, self.model.action_dim)
            best.load_state_dict(self.best_state)
            save_model(best, out / BEST_FILE, {**self.meta, "update": self.update, "metrics": metrics})
        buffer = io.BytesIO()
        state = {
            "configs": self.configs,
            "model": self.model.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "averaged": None if self.averaged is None else self.averaged.state_dict(),
            "generator": self.generator.get_state(),
            "precision": self.precision,
            "update": self.update,
            "best": self.best_metric,
            "best_update": self.best_update,
            "history": self.history,
        }
        torch.save(state, buffer)
        atomic_write_bytes(out / STATE_FILE, buffer.getvalue())
        atomic_write_json(out / METRICS_FILE, {"best_update": self.best_update, "history": self.history})

    def _resume(self, out: Path) -> None:
        """Continue the run saved in ``out`` where there is one; refuse one of another configuration."""
        state_path = out / STATE_FILE
        if not state_path.exists():
            return
        start_over = "delete it to start this training over (model.pt is replaced at the first validation)"
        state = load_torch_file(state_path, self.device, "not a readable training state", start_over)
        if not isinstance(state, dict) or "configs" not in state:
            raise ValueError(f"{state_path} is not an mbrl_gym training state; {start_over}")
        saved = comparable(state["configs"], ())
        if isinstance(saved.get("training"), dict):
            saved["training"] = {**_ADDED_FIELDS, **saved["training"]}
            if self._horizons_keep_with_more_updates():
                # The same run with another length: more updates continue from its state; fewer than it has
                # done train nothing and return its best so far.
                saved["training"]["n_updates"] = self.training.n_updates
        changed = config_differences(saved, comparable(self.configs, ()))
        if changed:
            raise ValueError(
                f"{out} holds a training run with another configuration ({'; '.join(changed)}); use a new folder"
            )
        self.model.load_state_dict(state["model"])
        self.optimizer.load_state_dict(state["optimizer"])
        if self.averaged is not None:
            self.averaged.load_state_dict(state["averaged"])
        generator_state = state["generator"]
        self.generator.set_state(
            generator_state.to(self.generator.device) if self.device.type == "cuda" else generator_state
        )
        self.precision = state.get("precision", "fp32")  # states written before precision existed ran fp32
        self.update, self.best_metric = state["update"], state["best"]
        self.best_update, self.history = state["best_update"], state["history"]
        self.best_state = self._state_copy()
        if self.update > 0 and (out / BEST_FILE).exists():  # the best so far is on disk
            remedy = f"delete it and {STATE_FILE} to start this training over"
            self.best_state = load_model(out / BEST_FILE, self.device, remedy=remedy)[0].state_dict()

    def _horizons_keep_with_more_updates(self) -> bool:
        """Whether the multi-step horizon of every update so far stays the same with another ``n_updates``: a
        linear schedule spread over ``n_updates`` (no ``schedule_steps``) would have used other horizons."""
        training = self.training
        return (
            training.horizon_schedule == "constant"
            or training.multi_step_horizon == 1
            or training.schedule_steps is not None
        )

    # -- bookkeeping -----------------------------------------------------------------------------

    def _record(self, metrics: dict[str, Any], writer: Any, bar: Any) -> None:
        """Keep a validation's metrics: history, curves, the best model, the checkpoint."""
        self.history.append(metrics)
        if writer is not None:
            for name in LOGGED:
                if name in metrics:
                    writer.add_scalar(f"model/{name}", metrics[name], self.update)
        # keep="last": every validation's weights replace the kept ones (the final weights are returned).
        improved = metrics["trajectory_mse"] < self.best_metric or self.training.keep == "last"
        if improved:
            self.best_metric, self.best_update = metrics["trajectory_mse"], self.update
            self.best_state = self._state_copy()
        if bar is not None:
            bar.set_postfix(traj_mse=f"{metrics['trajectory_mse']:.4g}", best=f"{self.best_metric:.4g}")
        if self.out_dir is not None:
            self._save_checkpoint(self.out_dir, metrics, improved)

    def _open_logs(self) -> tuple[Any, Any]:
        """The TensorBoard writer (with ``out_dir``) and the tqdm bar (with ``progress``), or None."""
        writer = bar = None
        if self.out_dir is not None:
            from torch.utils.tensorboard import SummaryWriter

            writer = SummaryWriter(str(self.out_dir / "tensorboard"))
        if self.progress and self.update < self.training.n_updates:
            from tqdm.auto import tqdm

            bar = tqdm(
                total=self.training.n_updates,
                initial=self.update,
                desc=f"training {self.model_config.kind} ensemble",
                unit="update",
                mininterval=2,
            )
        return writer, bar

    def _kept_model(self) -> DynamicsEnsemble:
        """The weights a validation measures and a kept model takes: the moving average where there is one."""
        return self.model if self.averaged is None else self.averaged

    def _state_copy(self) -> dict[str, torch.Tensor]:
        return {name: value.detach().clone() for name, value in self._kept_model().state_dict().items()}


def train_model(
    train: Trajectories,
    test: Trajectories,
    model_config: ModelConfig,
    training: TrainingConfig,
    out_dir: str | Path | None = None,
    meta: dict[str, Any] | None = None,
    progress: bool = True,
    sampler: WindowSource | None = None,
) -> FitResult:
    """Fit an ensemble on ``train`` and keep the version best on ``test``: ``Trainer(...).fit()``.

    The data are subsampled to the model's step (``model_config.dt``, a whole multiple of the
    data's). With ``out_dir``: ``model.pt`` (+ ``.json``) is the best model so far, written at
    every validation; ``training_state.pt`` lets a killed run resume from its last validation;
    ``metrics.json`` holds the history and ``tensorboard/`` the curves.

    ``sampler`` replaces the training windows drawn from ``train``: any ``WindowSource`` (e.g.
    ``mbrl_gym.integrations.torchrl.ReplayBufferSampler``), drawing at the model's step. ``train``
    still gives the data statistics, dt and sizes.
    """
    return Trainer(train, test, model_config, training, sampler).fit(out_dir, meta, progress)
