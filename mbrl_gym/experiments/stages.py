"""The work of one stage (collect, train, evaluate), as plain functions of plain dicts, so a process pool or a
Ray cluster can run them. Each catches its own failure and returns it as data, so one broken run never stops
the grid. Heavy imports stay inside the functions: a fresh worker pays only for what it runs.
"""

from __future__ import annotations

import json
import time
import traceback
from pathlib import Path
from typing import Any

from mbrl_gym.common.threads import configure_threads
from mbrl_gym.experiments.jobs import StageKind, StageOutcome

STAGE_MARKER = "experiment_stage.json"


def execute(kind: str, payload: dict[str, Any], threads: int) -> StageOutcome:
    """Run stage ``kind`` (a ``StageKind``: ``"dataset"``, ``"train"`` or ``"evaluate"``) on ``payload`` with
    ``threads`` torch threads; the outcome holds the stage's result or its error and traceback.

    Workers share the machine's cores, so each stage limits torch, OpenMP and BLAS to its share
    (``configure_threads``)."""
    started = time.perf_counter()
    try:
        configure_threads(threads)
        import mbrl_gym  # noqa: F401  (registers the environments in a fresh worker)

        stage = {StageKind.DATASET: run_dataset, StageKind.TRAIN: run_train, StageKind.EVALUATE: run_evaluation}
        return StageOutcome.success(stage[StageKind(kind)](payload))
    except Exception as error:  # noqa: BLE001  (recorded and reported; the grid goes on)
        return StageOutcome.failure(error, traceback.format_exc(), wall_s=time.perf_counter() - started)


def _read_marker(path: Path, config: dict[str, Any]) -> dict[str, Any] | None:
    if not path.exists():
        return None
    try:
        marker = json.loads(path.read_text())
    except json.JSONDecodeError:
        return None
    return marker if marker.get("config") == config else None


def run_dataset(job: dict[str, Any]) -> dict[str, Any]:
    """Make sure ``job["path"]`` holds a finished dataset: collect it if missing, finish an interrupted
    collection with its own stored config, or use a given Minari dataset as it is."""
    from mbrl_gym.common.io import atomic_write_json
    from mbrl_gym.data import CollectConfig, collect, collection_config

    path = Path(job["path"])
    marker_path = Path(job["marker"])
    marker = _read_marker(marker_path, job)
    if marker is not None:
        return {**marker["result"], "cached": True}
    started = time.perf_counter()
    stored = collection_config(path)
    if stored is not None:
        config = CollectConfig.from_dict(stored)  # the folder's own config: collect() resumes or returns at once
    elif path.exists() or job["collect"] is None:
        if not path.exists():
            raise FileNotFoundError(f"dataset {str(path)!r} does not exist")
        config = None  # a Minari dataset given as is
    else:
        config = CollectConfig.from_dict(job["collect"])
    summary = None
    if config is not None:
        result = collect(config, path, progress=False, log=None)
        summary = result.summary
    outcome = {"path": str(path), "wall_s": time.perf_counter() - started, "snapshots": summary}
    atomic_write_json(marker_path, {"config": job, "result": outcome})
    return {**outcome, "cached": False}


def run_train(job: dict[str, Any]) -> dict[str, Any]:
    """Train (or resume, or reuse) the model of a ``TrainJob`` (as a dict)."""
    from mbrl_gym.common.io import atomic_write_json
    from mbrl_gym.models.fit import train_from_dataset

    out = Path(job["out_dir"])
    marker = _read_marker(out / STAGE_MARKER, job)
    if marker is not None:
        return {**marker["result"], "cached": True}
    started = time.perf_counter()
    model = {k: v for k, v in job["model"].items() if k != "kind"}
    fit = train_from_dataset(
        job["dataset_path"],
        kind=job["kind"],
        out_dir=out,
        snapshots=job["snapshots"],
        model_overrides=model,
        training_overrides=job["training"],
        progress=False,
    )
    outcome = {
        "model_dir": str(out),
        "wall_s": time.perf_counter() - started,
        "samples_per_s": fit.samples_per_s,
        "best_update": fit.best_update,
        "best": _scalars(fit.best),
        "final": _scalars(fit.final),
    }
    atomic_write_json(out / STAGE_MARKER, {"config": job, "result": outcome})
    return {**outcome, "cached": False}


def _scalars(metrics: dict[str, Any]) -> dict[str, Any]:
    """The metrics that fit a summary table (per-member lists left out)."""
    return {k: v for k, v in metrics.items() if isinstance(v, (int, float, str)) or v is None}


def run_evaluation(job: dict[str, Any]) -> dict[str, Any]:
    """Evaluate (or resume) a run: ``job`` holds ``evaluation`` and ``planner`` dicts and ``eval_dir``."""
    from mbrl_gym.evaluation import EvaluationConfig, evaluate, finished_episodes
    from mbrl_gym.planning.config import PlannerConfig

    started = time.perf_counter()
    config = EvaluationConfig.from_dict(job["evaluation"])
    planner = PlannerConfig.from_dict(job["planner"])
    summary = evaluate(config, planner, out_dir=job["eval_dir"], progress=False)
    episodes = []
    for result in finished_episodes(job["eval_dir"], seeds=range(config.seed, config.seed + config.episodes)):
        record = result.to_dict()
        record.pop("reward_discrepancy", None)  # kept in the evaluation folder; too long for a summary
        episodes.append(record)
    return {
        "summary": summary,
        "episodes": episodes,
        "wall_s": time.perf_counter() - started,
    }
