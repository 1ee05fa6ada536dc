"""Expand an experiment into runs (task x variant x seed) and the shared stages they need.

A run needs a dataset (one per task and collection config, shared by every run on it), a trained model (one per
resolved model/training config, dataset and seed: variants that differ only in planning or evaluation share it)
and an evaluation. Stage folders are named by a hash of their config, so a changed config gets a new folder
and an unchanged one is reused.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path
from typing import Any

from mbrl_gym.experiments.config import ExperimentConfig, Variant
from mbrl_gym.models.config import model_preset
from mbrl_gym.planning.config import TRUE_MODEL, planner_preset

# Evaluation seeds of run seed s are s * EPISODE_SEED_STRIDE + 0, 1, ...: distinct episodes across seeds.
EPISODE_SEED_STRIDE = 1000


def config_hash(data: Any, length: int = 12) -> str:
    """A short stable hash of JSON-able ``data`` (key order does not matter)."""
    text = json.dumps(data, sort_keys=True, default=str, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:length]


@dataclasses.dataclass(frozen=True)
class DatasetJob:
    """A task's dataset.

    Attributes:
        key: unique id (task and hash).
        task: the dataset's task.
        path: absolute collection folder (or a Minari dataset folder).
        collect: the CollectConfig (as a dict) to collect with when ``path`` holds no collection yet; None for a
            dataset given by the user, which must exist.
        source: ``"cache"`` (collected into the results' cache), ``"default"`` (the default folder pattern) or
            ``"given"`` (``datasets``/``--dataset``).
    """

    key: str
    task: str
    path: str
    collect: dict[str, Any] | None
    source: str


@dataclasses.dataclass(frozen=True)
class TrainJob:
    """A model to train.

    Attributes:
        key: unique id (train task, kind and hash), also the folder name.
        dataset: the ``DatasetJob`` key it trains on.
        dataset_path: that dataset's folder.
        kind: ``"deterministic"`` or ``"stochastic"``.
        snapshots: train on these snapshots' episodes only; None: all.
        model: the resolved ModelConfig (dict).
        training: the resolved TrainingConfig (dict), seed included.
        out_dir: the model's folder (``model.pt``, ``metrics.json``, ...).
    """

    key: str
    dataset: str
    dataset_path: str
    kind: str
    snapshots: tuple[int, ...] | None
    model: dict[str, Any]
    training: dict[str, Any]
    out_dir: str


@dataclasses.dataclass(frozen=True)
class RunSpec:
    """One cell of the grid: a variant on a task with a seed.

    Attributes:
        run_id: ``<task>__<variant slug>__s<seed>``, the result file's name.
        task: the task planned on.
        variant: the variant.
        seed: the run's seed (training seed; evaluation seeds ``seed * 1000 + i``).
        dataset: key of its ``DatasetJob`` (None for the true model).
        train: key of its ``TrainJob`` (None for the true model).
        evaluation: the EvaluationConfig as a dict, ``model`` set to the model folder or ``"true"``.
        planner: the PlannerConfig as a dict.
        eval_dir: the evaluation's folder.
        config_hash: hash of everything that determines the result; a result file with another hash is stale.
    """

    run_id: str
    task: str
    variant: Variant
    seed: int
    dataset: str | None
    train: str | None
    evaluation: dict[str, Any]
    planner: dict[str, Any]
    eval_dir: str
    config_hash: str


@dataclasses.dataclass(frozen=True)
class Plan:
    """An expanded experiment: its runs and the datasets and models they share."""

    experiment: ExperimentConfig
    out_dir: Path
    cache_dir: Path
    runs: tuple[RunSpec, ...]
    datasets: dict[str, DatasetJob]
    trains: dict[str, TrainJob]

    def result_path(self, run_id: str) -> Path:
        return self.out_dir / "runs" / f"{run_id}.json"

    def error_path(self, run_id: str) -> Path:
        return self.out_dir / "runs" / f"{run_id}.error.json"


def _dataset_job(config: ExperimentConfig, task: str, cache_dir: Path) -> DatasetJob:
    if task in config.datasets:
        path = Path(config.datasets[task]).expanduser().resolve()
        if not path.exists():
            raise FileNotFoundError(f"dataset for {task}: no such folder {str(path)!r}")
        return DatasetJob(f"{task}-{config_hash(str(path))}", task, str(path), None, "given")
    collect = config.collect_config(task).to_dict()
    collect = json.loads(json.dumps(collect))
    if config.default_dataset_dir is not None:
        path = Path(config.default_dataset_dir.format(task=task)).expanduser().resolve()
        return DatasetJob(f"{task}-{config_hash(str(path))}", task, str(path), collect, "default")
    key = f"{task}-{config_hash(collect)}"
    return DatasetJob(key, task, str((cache_dir / "datasets" / key).resolve()), collect, "cache")


def expand(config: ExperimentConfig, out_dir: str | Path, cache_dir: str | Path | None = None) -> Plan:
    """The runs of ``config`` (tasks x their variants x seeds) and their shared stages.

    Args:
        config: the experiment.
        out_dir: the results folder (``runs/`` holds one JSON per run).
        cache_dir: where datasets, models and evaluation folders go; default ``<out_dir>/cache``.
    """
    out = Path(out_dir).expanduser().resolve()
    cache = Path(cache_dir).expanduser().resolve() if cache_dir is not None else out / "cache"
    datasets: dict[str, DatasetJob] = {}
    dataset_for_task: dict[str, str] = {}
    trains: dict[str, TrainJob] = {}
    runs: list[RunSpec] = []
    for task in config.tasks:
        for variant in config.variants_for(task):
            for seed in config.seeds:
                dataset_key = train_key = None
                train_record: dict[str, Any] | None = None
                if variant.learned:
                    train_task = variant.train_task or task
                    if train_task not in dataset_for_task:
                        job = _dataset_job(config, train_task, cache)
                        datasets[job.key] = job
                        dataset_for_task[train_task] = job.key
                    dataset_key = dataset_for_task[train_task]
                    train = _train_job(config, variant, train_task, seed, datasets[dataset_key], cache)
                    trains[train.key] = train
                    train_key = train.key
                    train_record = dataclasses.asdict(train)
                planner = planner_preset(task).replace(**config.planner_overrides).replace(**variant.planner_overrides)
                evaluation = {
                    "task": task,
                    "model": trains[train_key].out_dir if train_key else TRUE_MODEL,
                    "episodes": config.episodes,
                    "seed": seed * EPISODE_SEED_STRIDE,
                    "control_dt": None,
                    "time_limit_s": config.time_limit_s,
                    # Runs already share the cores between workers; more MuJoCo threads would oversubscribe.
                    "n_threads": 1,
                    "device": "cpu",
                    **variant.evaluation_overrides,
                }
                run_id = f"{task}__{variant.slug()}__s{seed}"
                record = {
                    "variant": variant.to_dict(),
                    "evaluation": evaluation,
                    "planner": planner.to_dict(),
                    "train": train_record,
                    "dataset": dataclasses.asdict(datasets[dataset_key]) if dataset_key else None,
                }
                digest = config_hash(record)
                eval_dir = cache / "evaluations" / f"{run_id}-{digest}"
                runs.append(
                    RunSpec(
                        run_id,
                        task,
                        variant,
                        seed,
                        dataset_key,
                        train_key,
                        evaluation,
                        json.loads(json.dumps(planner.to_dict())),
                        str(eval_dir),
                        digest,
                    )
                )
    return Plan(config, out, cache, tuple(runs), datasets, trains)


def _train_job(
    config: ExperimentConfig, variant: Variant, train_task: str, seed: int, dataset: DatasetJob, cache: Path
) -> TrainJob:
    model, training = model_preset(train_task, variant.model)  # type: ignore[arg-type]
    try:
        model = model.replace(**config.model_overrides).replace(**variant.model_overrides)
        training = training.replace(**config.training_overrides).replace(**variant.training_overrides, seed=seed)
    except (ValueError, TypeError) as error:
        raise ValueError(f"variant {variant.label!r} on {train_task}: {error}") from None
    model_dict = json.loads(model.to_json())
    training_dict = json.loads(training.to_json())
    identity = {
        "dataset": dataset.key,
        "snapshots": variant.snapshots,
        "model": model_dict,
        "training": training_dict,
    }
    key = f"{train_task}-{variant.model}-{config_hash(identity)}"
    return TrainJob(
        key=key,
        dataset=dataset.key,
        dataset_path=dataset.path,
        kind=variant.model,
        snapshots=variant.snapshots,
        model=model_dict,
        training=training_dict,
        out_dir=str(cache / "models" / key),
    )
