"""Run an experiment: datasets -> models -> evaluations, on local processes or a Ray cluster.

Stages form a graph (an evaluation waits for its model, a model for its dataset) and each starts as soon as
what it needs is done. One JSON per finished run lands in ``<out>/runs/``; a rerun skips runs whose JSON
holds the same config, and a killed one resumes (collection, training and evaluation resume in their own
folders). A failing stage is recorded in ``<out>/runs/<run>.error.json`` for every run that needed it.
"""

from __future__ import annotations

import dataclasses
import datetime
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

from mbrl_gym.common.io import atomic_write_json
from mbrl_gym.common.threads import available_cores, check_threads
from mbrl_gym.common.versions import library_versions, machine_record
from mbrl_gym.experiments.backends import BACKENDS, make_backend
from mbrl_gym.experiments.config import ExperimentConfig
from mbrl_gym.experiments.jobs import Job, JobId, StageKind, StageOutcome
from mbrl_gym.experiments.plan import Plan, RunSpec, expand
from mbrl_gym.experiments.scheduler import JobScheduler


@dataclasses.dataclass
class RunnerSummary:
    """What a call to ``run_experiment`` did.

    Attributes:
        out_dir: the results folder.
        total: runs in the experiment.
        skipped: runs already finished with the same config (not rerun).
        done: runs finished by this call.
        failed: run ids whose run failed (see their ``.error.json``).
        stages: stage jobs executed by this call, per kind (cached ones included).
    """

    out_dir: Path
    total: int
    skipped: int
    done: int
    failed: list[str]
    stages: dict[str, int]


def _finished(plan: Plan, run: RunSpec) -> bool:
    path = plan.result_path(run.run_id)
    if not path.exists():
        return False
    try:
        return json.loads(path.read_text()).get("config", {}).get("config_hash") == run.config_hash
    except json.JSONDecodeError:
        return False


def _run_record(plan: Plan, run: RunSpec) -> dict[str, Any]:
    return {
        "config_hash": run.config_hash,
        "variant": run.variant.to_dict(),
        "evaluation": run.evaluation,
        "planner": run.planner,
        "train": dataclasses.asdict(plan.trains[run.train]) if run.train else None,
        "dataset": dataclasses.asdict(plan.datasets[run.dataset]) if run.dataset else None,
    }


def run_experiment(
    config: ExperimentConfig,
    out_dir: str | Path,
    backend: str = "local",
    workers: int = 1,
    address: str | None = None,
    threads_per_worker: int | None = None,
    cache_dir: str | Path | None = None,
    progress: bool = True,
    ray_init: dict[str, Any] | None = None,
    log: Callable[[str], Any] | None = print,
) -> RunnerSummary:
    """Run (or resume) every run of ``config`` into ``out_dir``.

    Args:
        config: the experiment (see ``get_experiment``).
        out_dir: the results folder: ``experiment.json``, ``runs/<run>.json`` (and ``.error.json``), the cache.
        backend: ``"local"`` (processes on this machine) or ``"ray"``.
        workers: local processes running stages at once (1: in this process).
        address: the Ray cluster's address (``"auto"``, ``"ray://host:10001"``); None starts a local Ray.
        threads_per_worker: torch/MuJoCo threads per stage; default the cores this process may use divided by
            the workers (local) or 1 (Ray: each task reserves that many CPUs).
        cache_dir: where datasets, models and evaluation folders go; default ``<out_dir>/cache``.
        progress: a progress bar over the stages.
        ray_init: extra keyword arguments of ``ray.init`` (e.g. ``{"num_cpus": 2}``, a ``runtime_env``).
        log: where one-line messages go (None: silence).
    """
    _check_arguments(backend, workers, threads_per_worker)
    log = log or (lambda _message: None)
    plan = expand(config, out_dir, cache_dir)
    _write_header(plan)
    todo = [r for r in plan.runs if not _finished(plan, r)]
    skipped = len(plan.runs) - len(todo)
    if skipped:
        log(f"{config.name}: {skipped} of {len(plan.runs)} runs already finished, skipped")
    if threads_per_worker is None:
        threads_per_worker = 1 if backend == "ray" else max(1, available_cores() // workers)
    jobs = stage_graph(plan, todo)
    recorder = _RunRecorder(plan, todo)
    runner = make_backend(backend, workers, threads_per_worker, address, ray_init)
    try:
        JobScheduler(runner, recorder.settle, progress=progress, description=config.name).run(jobs)
    finally:
        runner.close()
    stages: dict[str, int] = {}
    for job in jobs:
        stages[job.kind.value] = stages.get(job.kind.value, 0) + 1
    if recorder.failed:
        log(f"{config.name}: {len(recorder.failed)} run(s) failed; see {plan.out_dir / 'runs'}/*.error.json")
    return RunnerSummary(plan.out_dir, len(plan.runs), skipped, recorder.done, recorder.failed, stages)


def _check_arguments(backend: str, workers: int, threads_per_worker: int | None) -> None:
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    if not isinstance(workers, int) or isinstance(workers, bool) or workers < 1:
        raise ValueError(f"workers must be a positive integer, got {workers!r}")
    check_threads(threads_per_worker, "threads_per_worker")


def _write_header(plan: Plan) -> None:
    """``experiment.json``: the experiment, its run ids (the report reads only these) and where it ran."""
    plan.out_dir.mkdir(parents=True, exist_ok=True)
    atomic_write_json(
        plan.out_dir / "experiment.json",
        {
            "experiment": plan.experiment.to_dict(),
            "run_ids": [r.run_id for r in plan.runs],
            "versions": library_versions(),
            "machine": machine_record(),
        },
    )


def stage_graph(plan: Plan, runs: list[RunSpec]) -> list[Job]:
    """The stage jobs of ``runs``: one evaluation each, after its model, after its dataset.

    Runs that share a dataset or a model share its job; the jobs come in the order they are first needed,
    seed by seed (every variant of the first seed, then of the next), so that a study stopped part way holds
    whole curves of its first seeds rather than every seed of its first variants.
    """
    jobs: dict[JobId, Job] = {}
    for run in sorted(runs, key=lambda run: run.seed):
        needs: tuple[JobId, ...] = ()
        if run.train is not None and run.dataset is not None:
            dataset = plan.datasets[run.dataset]
            dataset_id = JobId(StageKind.DATASET, dataset.key)
            marker = plan.cache_dir / "datasets" / f"{dataset.key}.json"
            jobs.setdefault(dataset_id, Job(dataset_id, {**dataclasses.asdict(dataset), "marker": str(marker)}))
            train_id = JobId(StageKind.TRAIN, run.train)
            jobs.setdefault(train_id, Job(train_id, dataclasses.asdict(plan.trains[run.train]), (dataset_id,)))
            needs = (train_id,)
        evaluate_id = JobId(StageKind.EVALUATE, run.run_id)
        payload = {"evaluation": run.evaluation, "planner": run.planner, "eval_dir": run.eval_dir}
        jobs[evaluate_id] = Job(evaluate_id, payload, needs)
    return list(jobs.values())


class _RunRecorder:
    """Writes each run's result (or error) JSON as soon as its evaluation job settles.

    Args:
        plan: the expanded experiment.
        runs: the runs being run.
    """

    def __init__(self, plan: Plan, runs: list[RunSpec]):
        self.plan = plan
        self.by_run = {r.run_id: r for r in runs}
        self.outcomes: dict[JobId, StageOutcome] = {}
        self.failed: list[str] = []
        self.done = 0

    def settle(self, job: Job, outcome: StageOutcome) -> None:
        """Keep ``outcome``; for an evaluation, write its run's JSON (``.error.json`` where it failed)."""
        self.outcomes[job.id] = outcome
        if job.kind is not StageKind.EVALUATE:
            return
        run = self.by_run[job.id.key]
        record = self._header(run)
        if not outcome.ok:
            self.failed.append(run.run_id)
            record.update(
                status="failed",
                stage=(outcome.failed_stage or job.id).kind.value,
                error=outcome.error,
                traceback=outcome.traceback,
            )
            atomic_write_json(self.plan.error_path(run.run_id), record)
            return
        record.update(status="done", **self._results(run, outcome))
        atomic_write_json(self.plan.result_path(run.run_id), record)
        self.plan.error_path(run.run_id).unlink(missing_ok=True)
        self.done += 1

    def _header(self, run: RunSpec) -> dict[str, Any]:
        return {
            "run_id": run.run_id,
            "experiment": self.plan.experiment.name,
            "task": run.task,
            "variant": run.variant.label,
            "series": run.variant.series_name,
            "x": run.variant.x,
            "model": run.variant.model,
            "train_task": (run.variant.train_task or run.task) if run.variant.learned else None,
            "seed": run.seed,
            "config": _run_record(self.plan, run),
            "finished_at": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
            "versions": library_versions(),
            "machine": machine_record(),
        }

    def _stage_result(self, kind: StageKind, key: str | None) -> dict[str, Any] | None:
        outcome = self.outcomes.get(JobId(kind, key)) if key else None
        return None if outcome is None else outcome.result

    def _results(self, run: RunSpec, outcome: StageOutcome) -> dict[str, Any]:
        """A finished run's ``metrics``, ``timings`` and ``paths``."""
        dataset = self._stage_result(StageKind.DATASET, run.dataset)
        train = self._stage_result(StageKind.TRAIN, run.train)
        summary = outcome.result["summary"]
        model = None if train is None else {k: train[k] for k in ("best_update", "best", "final")}
        return {
            "metrics": {
                "score": summary["score"],
                "task_score": summary["task_score"],
                "episodes": outcome.result["episodes"],
                "replan_time_s_median": summary["replan_time_s_median"],
                "reward_discrepancy_mean": summary["reward_discrepancy_mean"],
                "reward_discrepancy_p20_p80": summary["reward_discrepancy_p20_p80"],
                "model": model,
                "dataset_snapshots": None if dataset is None else dataset.get("snapshots"),
            },
            "timings": {
                "dataset_s": None if dataset is None else dataset["wall_s"],
                "train_s": None if train is None else train["wall_s"],
                "train_samples_per_s": None if train is None else train["samples_per_s"],
                "evaluate_s": outcome.result["wall_s"],
            },
            "paths": {
                "dataset": None if dataset is None else dataset["path"],
                "model": None if train is None else train["model_dir"],
                "evaluation": run.eval_dir,
            },
        }
