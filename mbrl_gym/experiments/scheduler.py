"""Run a graph of stage jobs on a backend: each job as soon as the jobs it needs are done and a worker is free.

A job whose dependency failed is not run: it fails at once with the dependency's error, so one broken
dataset or model fails exactly the runs that needed it and the rest of the grid goes on.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

from mbrl_gym.experiments.backends import Backend
from mbrl_gym.experiments.jobs import Job, JobId, StageKind, StageOutcome

_STAGE_RANK = {kind: rank for rank, kind in enumerate(StageKind)}


class JobScheduler:
    """Submits the jobs of a graph to a backend in dependency order and collects their outcomes.

    Args:
        backend: where the jobs run (``make_backend``); the scheduler does not close it.
        on_settled: called with each job and its outcome as soon as the outcome is known, in that order
            (a job failed through a dependency included).
        progress: a tqdm bar over the jobs, with the number of failed leaf jobs (those nothing needs: the
            runs) as its postfix.
        description: the bar's label.
    """

    def __init__(
        self,
        backend: Backend,
        on_settled: Callable[[Job, StageOutcome], Any] | None = None,
        progress: bool = False,
        description: str = "",
    ):
        self.backend = backend
        self.on_settled = on_settled
        self.progress = progress
        self.description = description
        self._results: dict[JobId, StageOutcome] = {}
        self._leaves: set[JobId] = set()
        self._failed_leaves = 0
        self._bar: Any = None

    def run(self, jobs: Sequence[Job]) -> dict[JobId, StageOutcome]:
        """Run ``jobs`` (each one's ``needs`` among them) and return every job's outcome.

        Raises:
            RuntimeError: a job needs one that is not in ``jobs`` (the graph is incomplete).
        """
        self._results = {}
        self._leaves = {job.id for job in jobs} - {need for job in jobs for need in job.needs}
        self._failed_leaves = 0
        self._bar = self._progress_bar(len(jobs))
        waiting = {job.id: job for job in jobs}
        pending: dict[Any, Job] = {}
        try:
            while waiting or pending:
                progressed = self._submit_ready(waiting, pending)
                if not pending:
                    if waiting and not progressed:
                        raise RuntimeError(f"stages wait on stages that never run: {sorted(map(str, waiting))}")
                    continue
                for handle in self.backend.wait(list(pending)):
                    job = pending.pop(handle)
                    self._settle(job, self.backend.result(handle).blamed_on(job.id))
        finally:
            if self._bar is not None:
                self._bar.close()
        return self._results

    def _submit_ready(self, waiting: dict[JobId, Job], pending: dict[Any, Job]) -> bool:
        """Fail every waiting job whose dependency failed, then submit ready jobs while the backend has a free slot.

        Later stages go first (an evaluation before a new model, a model before a new dataset), ties in graph
        order: a free worker finishes a run before it starts the next one's work, so a study stopped part way
        holds finished runs, and its first results come in minutes rather than after the last model.
        Returns whether it failed or submitted any job.
        """
        waited = len(waiting)
        ready: list[Job] = []
        for job_id, job in list(waiting.items()):
            if not all(need in self._results for need in job.needs):
                continue
            broken = [need for need in job.needs if not self._results[need].ok]
            if broken:
                del waiting[job_id]
                self._settle(job, self._results[broken[0]].caused(job.id, broken[0]))
            else:
                ready.append(job)
        ready.sort(key=lambda job: -_STAGE_RANK[job.kind])  # stable: graph order within a stage
        slots = self.backend.slots
        for job in ready:
            if slots is not None and len(pending) >= slots:
                break
            del waiting[job.id]
            pending[self.backend.submit(job)] = job
        return len(waiting) < waited

    def _settle(self, job: Job, outcome: StageOutcome) -> None:
        self._results[job.id] = outcome
        if not outcome.ok and job.id in self._leaves:
            self._failed_leaves += 1
        if self.on_settled is not None:
            self.on_settled(job, outcome)
        if self._bar is not None:
            self._bar.update(1)
            if self._failed_leaves:
                self._bar.set_postfix(failed=self._failed_leaves)

    def _progress_bar(self, total: int) -> Any:
        if not self.progress or not total:
            return None
        from tqdm.auto import tqdm

        return tqdm(total=total, desc=self.description, unit="stage")
