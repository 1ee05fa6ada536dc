"""Where stage jobs run: in this process, in a local process pool, or as Ray tasks.

Every backend has the same four methods (``Backend``): ``submit`` a job and get a handle, ``wait`` until at
least one handle has finished, read its ``result`` (a ``StageOutcome``; a worker that died becomes a failed
outcome, never an exception), and ``close``; and ``slots``, how many jobs it runs at once, so that the
scheduler can keep the rest back and choose which runs next.
"""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing
from typing import Any, Protocol

from mbrl_gym.common.threads import configure_threads
from mbrl_gym.experiments.jobs import Job, StageOutcome
from mbrl_gym.experiments.stages import execute

BACKENDS = ("local", "ray")


class Backend(Protocol):
    """What the scheduler needs of a place that runs stage jobs."""

    @property
    def slots(self) -> int | None:
        """Jobs it runs at once; None where it schedules any number itself (Ray's cluster)."""
        ...

    def submit(self, job: Job) -> Any:
        """Start ``job``; returns a hashable handle."""
        ...

    def wait(self, handles: list[Any]) -> list[Any]:
        """Block until at least one of ``handles`` has finished; returns the finished ones."""
        ...

    def result(self, handle: Any) -> StageOutcome:
        """The outcome of a finished handle."""
        ...

    def close(self) -> None: ...


class _Done:
    """A finished stage's outcome, as a hashable handle."""

    def __init__(self, outcome: StageOutcome):
        self.outcome = outcome


class InlineBackend:
    """Runs each stage in this process as it is submitted (``workers=1``: no start-up cost, same results).

    Args:
        threads: torch/OpenMP/MuJoCo threads of every stage.
    """

    slots = 1

    def __init__(self, threads: int):
        self.threads = threads
        configure_threads(threads)

    def submit(self, job: Job) -> Any:
        return _Done(execute(job.kind, job.payload, self.threads))

    def wait(self, handles: list[Any]) -> list[Any]:
        return list(handles)

    def result(self, handle: Any) -> StageOutcome:
        return handle.outcome

    def close(self) -> None:
        pass


def _init_worker(threads: int) -> None:
    configure_threads(threads)


class PoolBackend:
    """A ``ProcessPoolExecutor`` of ``workers`` spawned processes (spawn, not fork: forking a process that
    already runs torch's and MuJoCo's threads can deadlock).

    Args:
        workers: processes running stages at once.
        threads: torch/OpenMP/MuJoCo threads per process.
    """

    def __init__(self, workers: int, threads: int):
        self.threads = threads
        self.slots = workers
        self.pool = cf.ProcessPoolExecutor(
            max_workers=workers,
            mp_context=multiprocessing.get_context("spawn"),
            initializer=_init_worker,
            initargs=(threads,),
        )

    def submit(self, job: Job) -> Any:
        return self.pool.submit(execute, job.kind, job.payload, self.threads)

    def wait(self, handles: list[Any]) -> list[Any]:
        done, _ = cf.wait(handles, return_when=cf.FIRST_COMPLETED)
        return list(done)

    def result(self, handle: Any) -> StageOutcome:
        try:
            return handle.result()
        except Exception as error:  # noqa: BLE001  (a worker died: BrokenProcessPool and the like)
            return StageOutcome.failure(error)

    def close(self) -> None:
        self.pool.shutdown(wait=True, cancel_futures=True)


class RayBackend:
    """Ray tasks of ``threads`` CPUs each, on the cluster at ``address`` (None: start a local one).
    The workers need mbrl_gym installed (or a ``runtime_env`` of the cluster that provides it).

    Args:
        address: the cluster (``"auto"``, ``"ray://host:10001"``); None starts a local Ray.
        threads: CPUs each task reserves, and its torch threads.
        init_kwargs: extra keyword arguments of ``ray.init``.
    """

    slots: int | None = None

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

    def submit(self, job: Job) -> Any:
        return self.remote.remote(job.kind, job.payload, self.threads)

    def wait(self, handles: list[Any]) -> list[Any]:
        done, _ = self.ray.wait(handles, num_returns=1)
        return done

    def result(self, handle: Any) -> StageOutcome:
        try:
            return self.ray.get(handle)
        except Exception as error:  # noqa: BLE001  (a task or its worker died)
            return StageOutcome.failure(error)

    def close(self) -> None:
        if self.started:
            self.ray.shutdown()


def make_backend(
    backend: str, workers: int, threads: int, address: str | None = None, ray_init: dict[str, Any] | None = None
) -> Backend:
    """The backend named ``backend`` (one of ``BACKENDS``): Ray, this process (``workers=1``) or a pool."""
    if backend == "ray":
        return RayBackend(address, threads, ray_init)
    if workers == 1:
        return InlineBackend(threads)
    return PoolBackend(workers, threads)
