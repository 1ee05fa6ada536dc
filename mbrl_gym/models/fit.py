"""Train a dynamics model from a collected dataset: the library side of ``mbrl-gym train-model``."""

from __future__ import annotations

import math
from collections.abc import Iterable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from mbrl_gym.common.device import resolve_device
from mbrl_gym.common.timesteps import multiple_of
from mbrl_gym.envs.task_spec import TaskSpec, get_task_spec
from mbrl_gym.models.config import MODEL_PRESETS, ModelKind, model_preset
from mbrl_gym.models.data import Trajectories, mixed_training
from mbrl_gym.models.trainer import FitResult, Trainer

if TYPE_CHECKING:
    from mbrl_gym.data.loader import EpisodeDataset


def train_from_dataset(
    source: Any,
    kind: ModelKind = "deterministic",
    out_dir: str | Path | None = None,
    snapshots: Iterable[int] | int | None = None,
    model_overrides: dict[str, Any] | None = None,
    training_overrides: dict[str, Any] | None = None,
    progress: bool = True,
    clip_position_limits: bool = False,
    project_unit_pairs: bool = False,
    added: Any = None,
    added_share: float | None = None,
) -> FitResult:
    """Fit the task's Table 1 model of ``kind`` (with overrides) on a dataset's training episodes,
    validating on its held-out ones (the split stored with the dataset). For a task without a Table 1
    preset the model's time step defaults to the dataset's control step.

    Args:
        source: what ``mbrl_gym.data.load_episodes`` accepts (a collection folder, a Minari id, ...).
        kind: ``"deterministic"`` or ``"stochastic"``.
        out_dir: where ``model.pt``, its JSON, metrics, TensorBoard logs and the resumable training
            state go.
        snapshots: train on these snapshots' episodes only (the paper's dataset-quality study).
        model_overrides, training_overrides: fields of ``ModelConfig`` / ``TrainingConfig``.
        clip_position_limits: the model clips its predictions of the task's limited-joint positions to their
            ranges (``TaskSpec.position_limits`` into ``ModelConfig.position_limits``).
        project_unit_pairs: the model keeps its predictions of angles observed as (cosine, sine) pairs on the
            unit circle (``TaskSpec.unit_pairs`` into ``ModelConfig.unit_pairs``).
        added: more episodes of the same task and control step to train on beside the dataset's: an
            ``EpisodeDataset`` (e.g. a true-model evaluation's episodes, ``mbrl_gym.evaluation.evaluation_episodes``)
            or what ``load_episodes`` accepts. They are split 80/20 by episode (their stored split where they
            have one) and their held-out episodes join the validation.
        added_share: with ``added``, the share of every batch drawn from its training episodes, the rest from the
            dataset's, and the validation weighted alike (strictly between 0 and 1); None draws every window
            alike from the pooled episodes.
    """
    from mbrl_gym.data.loader import load_episodes

    if added_share is not None:
        if added is None:
            raise ValueError("added_share is the share of each batch from the added episodes: give them (added=...)")
        if not 0.0 < added_share < 1.0:
            raise ValueError(f"added_share is a share of each batch, strictly between 0 and 1, got {added_share}")
    episodes = load_episodes(source, snapshots=snapshots)
    task = episodes.info.task
    if task is None:
        raise ValueError(f"dataset {episodes.info.dataset_id} does not say which task it comes from")
    spec = get_task_spec(task)
    model_config, training = model_preset(task, kind)
    model_overrides = dict(model_overrides or {})
    if spec.name not in MODEL_PRESETS and model_overrides.get("dt") is None and episodes.info.control_dt is not None:
        # Table 1 gives no model step for this task: step at the data's own control step, which always fits.
        model_overrides["dt"] = float(episodes.info.control_dt)
    if clip_position_limits:
        model_overrides["position_limits"] = spec.require_position_limits("clip_position_limits")
    if project_unit_pairs:
        model_overrides["unit_pairs"] = spec.require_unit_pairs("project_unit_pairs")
    model_config = model_config.replace(**model_overrides)
    training = training.replace(**(training_overrides or {}))
    data_dt = episodes.info.control_dt
    if "dt" not in model_overrides and data_dt is not None and multiple_of(model_config.dt, data_dt) is None:
        # Table 1's step assumes data at the physics step; say which steps this dataset allows.
        below, above = math.floor(model_config.dt / data_dt) * data_dt, math.ceil(model_config.dt / data_dt) * data_dt
        nearest = " or ".join(f"{step:.6g} s" for step in (below, above) if step > 0)
        raise ValueError(
            f"{spec.name}'s {kind} model steps every {model_config.dt:g} s (Table 1), not a whole multiple of dataset "
            f"{episodes.info.dataset_id}'s control step {data_dt:g} s: give the model a step the data allow "
            f"(train-model --dt, model_overrides['dt']), e.g. {nearest}"
        )
    episodes.check_compatible(spec, control_dt=model_config.dt)
    train, test = episodes.split()
    for part, name in ((train, "training"), (test, "test")):
        if len(part) == 0:
            raise ValueError(
                f"dataset {episodes.info.dataset_id}: its {name} split is empty ({len(episodes)} episodes selected); "
                "the split is by episode within each snapshot, so record at least 2 episodes per snapshot"
            )
    meta = {
        "task": spec.name,
        "dataset": episodes.info.dataset_id,
        "snapshots": sorted({e.snapshot for e in episodes if e.snapshot is not None}),
        "observation_layout": spec.layout.sizes(),
        "train_episodes": len(train),
        "test_episodes": len(test),
    }
    train_data, test_data = Trajectories.from_episodes(train), Trajectories.from_episodes(test)
    sampler, test_shares = None, None
    if added is not None:
        added_train, added_test = _added_split(added, episodes, spec, model_config.dt)
        meta["added"] = {
            "source": added_train.info.dataset_id,
            "share": added_share,
            "train_episodes": len(added_train),
            "test_episodes": len(added_test),
        }
        extra_train, extra_test = Trajectories.from_episodes(added_train), Trajectories.from_episodes(added_test)
        if added_share is not None:
            k = multiple_of(model_config.dt, train_data.dt)
            assert k is not None  # the dataset's step was checked above
            device = resolve_device(training.device, "TrainingConfig.device")
            sampler, test_shares = mixed_training(
                [(train_data, test_data, 1 - added_share), (extra_train, extra_test, added_share)],
                training.multi_step_horizon,
                device,
                substeps=k,
            )
        # The pooled episodes give the data statistics (and the validation, where windows are drawn alike).
        train_data, test_data = _pooled(train_data, extra_train), _pooled(test_data, extra_test)
    trainer = Trainer(train_data, test_data, model_config, training, sampler=sampler, test_shares=test_shares)
    result = trainer.fit(out_dir, meta, progress)
    if out_dir is not None:
        write_open_loop_plot(result.model, test_data, Path(out_dir) / "open_loop.png", spec.layout.sizes())
    return result


def _pooled(first: Trajectories, second: Trajectories) -> Trajectories:
    return Trajectories(first.observations + second.observations, first.actions + second.actions, first.dt)


def _added_split(
    added: Any, dataset: EpisodeDataset, spec: TaskSpec, model_dt: float
) -> tuple[EpisodeDataset, EpisodeDataset]:
    """``added`` loaded and checked against the dataset it joins (task, sizes, control step), split by episode."""
    from mbrl_gym.data.loader import EpisodeDataset, load_episodes

    extra = added if isinstance(added, EpisodeDataset) else load_episodes(added)
    name = extra.info.dataset_id
    extra.check_compatible(spec, control_dt=model_dt)
    if (
        extra.info.control_dt is None
        or dataset.info.control_dt is None
        or (multiple_of(extra.info.control_dt, dataset.info.control_dt) != 1)
    ):
        raise ValueError(
            f"the added episodes ({name}) step every {extra.info.control_dt} s and dataset "
            f"{dataset.info.dataset_id} every {dataset.info.control_dt} s: add episodes recorded at the dataset's "
            "control step (evaluate --control-dt)"
        )
    train, test = extra.split()
    if len(train) == 0 or len(test) == 0:
        raise ValueError(
            f"the added episodes ({name}) are {len(extra)}: at least 2 are needed, one to train on and one held out"
        )
    return train, test


def write_open_loop_plot(
    model: Any, test: Trajectories, path: Path, layout: dict[str, int], horizon_s: float = 1.0
) -> Path:
    """The open-loop check of a trained model on held-out episodes: recorded vs predicted trajectories
    of up to 4 observation dimensions from 3 start states (``horizon_s``, capped by the episodes)."""
    from mbrl_gym.models.open_loop import open_loop_predictions, plot_open_loop

    # Short held-out episodes (quick runs) cap the prediction, one model step below their length.
    longest_s = max(len(a) for a in test.actions) * test.dt
    prediction = open_loop_predictions(model, test, horizon_s=max(model.dt, min(horizon_s, longest_s - model.dt)))
    labels = [f"{key}[{i}]" if size > 1 else key for key, size in layout.items() for i in range(size)]
    if len(labels) != model.obs_dim:
        labels = [f"obs[{d}]" for d in range(model.obs_dim)]
    return plot_open_loop(
        prediction,
        path,
        dims=list(range(min(4, model.obs_dim))),
        labels=labels[:4],
        title="held-out episodes: recorded (black) vs model members (blue), mean dashed",
    )
