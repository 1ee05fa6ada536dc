"""Run an experiment: datasets -> models -> evaluations, on local processes or a Ray cluster.

Stages form a graph (an evaluation waits for its model, a model for its dataset) and each starts as soon as
what it needs is done. One JSON per finished run lands in ``<out>/runs/``; a rerun skips runs whose JSON
holds the same config, and a killed one resumes (collection, training and evaluation resume in their own
folders). A failing stage is recorded in ``<out>/runs/<run>.error.json`` for every run that needed it.
"""

from __future__ import annotations

import concurrent.futures as cf
import dataclasses
import datetime
import json
import multiprocessing
from collections.abc import Callable
from pathlib import Path
from typing import Any

from mbrl_gym.common.io import atomic_write_json
from mbrl_gym.common.threads import available_cores, check_threads, configure_threads
from mbrl_gym.common.versions import library_versions, machine_record
from mbrl_gym.experiments.config import ExperimentConfig
from mbrl_gym.experiments.plan import Plan, RunSpec, expand
from mbrl_gym.experiments.stages import execute

BACKENDS = ("local", "ray")


# -- backends: submit(kind, payload) -> handle; wait(handles) -> finished handles; result(handle) -> dict


class _Done:
    """A finished stage's outcome, as a hashable handle."""

    def __init__(self, outcome: dict[str, Any]):
        self.outcome = outcome


class _InlineBackend:
    """Runs each stage in this process as it is submitted (``workers=1``: no start-up cost, same results)."""

    def __init__(self, threads: int):
        self.threads = threads
        configure_threads(threads)

    def submit(self, kind: str, payload: dict[str, Any]) -> Any:
        return _Done(execute(kind, payload, self.threads))

    def wait(self, handles: list[Any]) -> list[Any]:
        return list(handles)

    def result(self, handle: Any) -> dict[str, Any]:
        return handle.outcome

    def close(self) -> None:
        pass


def _init_worker(threads: int) -> None:
    configure_threads(threads)


class _PoolBackend:
    """A ``ProcessPoolExecutor`` of ``workers`` spawned processes (spawn, not fork: forking a process that
    already runs torch's and MuJoCo's threads can deadlock)."""

    def __init__(self, workers: int, threads: int):
        self.threads = threads
        self.pool = cf.ProcessPoolExecutor(
            max_workers=workers,
            mp_context=multiprocessing.get_context("spawn"),
            initializer=_init_worker,
            initargs=(threads,),
        )

    def submit(self, kind: str, payload: dict[str, Any]) -> Any:
        return self.pool.submit(execute, kind, payload, self.threads)

    def wait(self, handles: list[Any]) -> list[Any]:
        done, _ = cf.wait(handles, return_when=cf.FIRST_COMPLETED)
        return list(done)

    def result(self, handle: Any) -> dict[str, Any]:
        try:
            return handle.result()
        except Exception as error:  # noqa: BLE001  (a worker died: BrokenProcessPool and the like)
            return {"ok": False, "error": f"{type(error).__name__}: {error}", "traceback": ""}

    def close(self) -> None:
        self.pool.shutdown(wait=True, cancel_futures=True)


class _RayBackend:
    """Ray tasks of ``cpus_per_task`` CPUs each, on the cluster at ``address`` (None: start a local one).
    The workers need mbrl_gym installed (or a ``runtime_env`` of the cluster that provides it)."""

    def __init__(self, address: str | None, threads: int, init_kwargs: dict[str, Any] | None = None):
        try:
            import ray
        except ImportError:
            raise ValueError("the ray backend needs Ray: pip install 'mbrl-gym[ray]'") from None
        self.ray = ray
        self.started = False
        if not ray.is_initialized():
            ray.init(address=address, **(init_kwargs or {}))
            self.started = True
        self.threads = threads
        self.remote = ray.remote(num_cpus=threads)(execute)

    def submit(self, kind: str, payload: dict[str, Any]) -> Any:
        return self.remote.remote(kind, payload, self.threads)

    def wait(self, handles: list[Any]) -> list[Any]:
        done, _ = self.ray.wait(handles, num_returns=1)
        return done

    def result(self, handle: Any) -> dict[str, Any]:
        try:
            return self.ray.get(handle)
        except Exception as error:  # noqa: BLE001  (a task or its worker died)
            return {"ok": False, "error": f"{type(error).__name__}: {error}", "traceback": ""}

    def close(self) -> None:
        if self.started:
            self.ray.shutdown()


# -- the runner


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
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    if not isinstance(workers, int) or isinstance(workers, bool) or workers < 1:
        raise ValueError(f"workers must be a positive integer, got {workers!r}")
    check_threads(threads_per_worker, "threads_per_worker")
    log = log or (lambda _message: None)
    plan = expand(config, out_dir, cache_dir)
    plan.out_dir.mkdir(parents=True, exist_ok=True)
    atomic_write_json(
        plan.out_dir / "experiment.json",
        {
            "experiment": config.to_dict(),
            "run_ids": [r.run_id for r in plan.runs],
            "versions": library_versions(),
            "machine": machine_record(),
        },
    )
    todo = [r for r in plan.runs if not _finished(plan, r)]
    skipped = len(plan.runs) - len(todo)
    if skipped:
        log(f"{config.name}: {skipped} of {len(plan.runs)} runs already finished, skipped")
    if threads_per_worker is None:
        threads_per_worker = 1 if backend == "ray" else max(1, available_cores() // workers)

    # The stage graph of the runs still to do: job id -> (kind, payload, dependencies).
    jobs: dict[str, tuple[str, dict[str, Any], list[str]]] = {}
    for run in todo:
        deps: list[str] = []
        if run.train is not None:
            dataset = plan.datasets[run.dataset]  # type: ignore[index]
            dataset_id = f"dataset:{dataset.key}"
            marker = plan.cache_dir / "datasets" / f"{dataset.key}.json"
            jobs.setdefault(dataset_id, ("dataset", {**dataclasses.asdict(dataset), "marker": str(marker)}, []))
            train_id = f"train:{run.train}"
            jobs.setdefault(train_id, ("train", dataclasses.asdict(plan.trains[run.train]), [dataset_id]))
            deps = [train_id]
        payload = {"evaluation": run.evaluation, "planner": run.planner, "eval_dir": run.eval_dir}
        jobs[f"evaluate:{run.run_id}"] = ("evaluate", payload, deps)

    if backend == "ray":
        runner: Any = _RayBackend(address, threads_per_worker, ray_init)
    elif workers == 1:
        runner = _InlineBackend(threads_per_worker)
    else:
        runner = _PoolBackend(workers, threads_per_worker)

    results: dict[str, dict[str, Any]] = {}
    bar = None
    if progress and jobs:
        from tqdm.auto import tqdm

        bar = tqdm(total=len(jobs), desc=f"{config.name}", unit="stage")
    failed: list[str] = []
    done = 0
    by_run = {r.run_id: r for r in todo}
    try:
        pending: dict[Any, str] = {}
        waiting = dict(jobs)
        while waiting or pending:
            for job_id, (kind, payload, deps) in list(waiting.items()):
                if all(d in results for d in deps):
                    del waiting[job_id]
                    broken = [d for d in deps if not results[d]["ok"]]
                    if broken:
                        cause = results[broken[0]]
                        results[job_id] = {
                            "ok": False,
                            "error": f"{broken[0]} failed: {cause['error']}",
                            "traceback": cause.get("traceback", ""),
                            "failed_stage": cause.get("failed_stage", broken[0]),
                        }
                        _settle(plan, by_run, job_id, results, failed)
                        if bar is not None:
                            bar.update(1)
                        continue
                    pending[runner.submit(kind, payload)] = job_id
            if not pending:
                if waiting:
                    raise RuntimeError(f"stages wait on stages that never run: {sorted(waiting)}")
                continue
            for handle in runner.wait(list(pending)):
                job_id = pending.pop(handle)
                outcome = runner.result(handle)
                if not outcome["ok"]:
                    outcome.setdefault("failed_stage", job_id)
                results[job_id] = outcome
                if job_id.startswith("evaluate:"):
                    done += _settle(plan, by_run, job_id, results, failed)
                if bar is not None:
                    bar.update(1)
                    if failed:
                        bar.set_postfix(failed=len(failed))
    finally:
        if bar is not None:
            bar.close()
        runner.close()
    stages: dict[str, int] = {}
    for kind, _payload, _deps in jobs.values():
        stages[kind] = stages.get(kind, 0) + 1
    if failed:
        log(f"{config.name}: {len(failed)} run(s) failed; see {plan.out_dir / 'runs'}/*.error.json")
    return RunnerSummary(plan.out_dir, len(plan.runs), skipped, done, failed, stages)


def _settle(
    plan: Plan, by_run: dict[str, RunSpec], job_id: str, results: dict[str, dict[str, Any]], failed: list[str]
) -> int:
    """Write the result (or error) JSON of an evaluation job's run; 1 if it finished."""
    if not job_id.startswith("evaluate:"):
        return 0
    run = by_run[job_id.split(":", 1)[1]]
    outcome = results[job_id]
    record = {
        "run_id": run.run_id,
        "experiment": plan.experiment.name,
        "task": run.task,
        "variant": run.variant.label,
        "series": run.variant.series_name,
        "x": run.variant.x,
        "model": run.variant.model,
        "train_task": (run.variant.train_task or run.task) if run.variant.learned else None,
        "seed": run.seed,
        "config": _run_record(plan, run),
        "finished_at": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "versions": library_versions(),
        "machine": machine_record(),
    }
    if not outcome["ok"]:
        failed.append(run.run_id)
        record.update(
            status="failed",
            stage=outcome.get("failed_stage", job_id).split(":", 1)[0],
            error=outcome["error"],
            traceback=outcome.get("traceback", ""),
        )
        atomic_write_json(plan.error_path(run.run_id), record)
        return 0
    dataset = results.get(f"dataset:{run.dataset}") if run.dataset else None
    train = results.get(f"train:{run.train}") if run.train else None
    summary = outcome["summary"]
    record.update(
        status="done",
        metrics={
            "score": summary["score"],
            "task_score": summary["task_score"],
            "episodes": outcome["episodes"],
            "replan_time_s_median": summary["replan_time_s_median"],
            "reward_discrepancy_mean": summary["reward_discrepancy_mean"],
            "reward_discrepancy_p20_p80": summary["reward_discrepancy_p20_p80"],
            "model": None
            if train is None
            else {"best_update": train["best_update"], "best": train["best"], "final": train["final"]},
            "dataset_snapshots": None if dataset is None else dataset.get("snapshots"),
        },
        timings={
            "dataset_s": None if dataset is None else dataset["wall_s"],
            "train_s": None if train is None else train["wall_s"],
            "train_samples_per_s": None if train is None else train["samples_per_s"],
            "evaluate_s": outcome["wall_s"],
        },
        paths={
            "dataset": None if dataset is None else dataset["path"],
            "model": None if train is None else train["model_dir"],
            "evaluation": run.eval_dir,
        },
    )
    atomic_write_json(plan.result_path(run.run_id), record)
    plan.error_path(run.run_id).unlink(missing_ok=True)
    return 1
