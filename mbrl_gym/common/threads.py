"""How many threads a job uses: one policy for torch, OpenMP/BLAS and MuJoCo's rollout pool.

Every long job (the collection agent, model training, planning with a learned model or the simulator) takes
``n_threads``. ``None`` means :func:`default_threads`; see docs/benchmarks.md ("Threads") for the measurements
behind it.
"""

from __future__ import annotations

import os

_THREAD_ENV_VARS = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")


def available_cores() -> int:
    """Cores this process may run on (its CPU affinity, which containers and ``taskset`` narrow)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # not on Linux
        return max(1, os.cpu_count() or 1)


def default_threads() -> int:
    """The thread count a job uses when none is given: all cores this process may use."""
    return available_cores()


def check_threads(n_threads: object, what: str = "n_threads") -> int | None:
    """``n_threads`` as an int (None stays None); a clear ``ValueError`` for anything but a positive integer."""
    if n_threads is None:
        return None
    if isinstance(n_threads, bool) or not isinstance(n_threads, int) or n_threads < 1:
        raise ValueError(f"{what} must be a positive integer (or None for the default), got {n_threads!r}")
    return n_threads


def configure_threads(n_threads: int | None = None) -> int:
    """Limit this process to ``n_threads`` compute threads (default :func:`default_threads`); returns the count.

    Sets torch's intra-op threads and, for libraries that have not started their pools yet, the OpenMP/BLAS
    environment variables. MuJoCo's pool takes the count from the job (``SimulatorDynamics(n_threads=...)``).
    """
    threads = check_threads(n_threads) or default_threads()
    for name in _THREAD_ENV_VARS:
        os.environ[name] = str(threads)
    import torch

    if torch.get_num_threads() != threads:
        torch.set_num_threads(threads)
    return threads


__all__ = ["available_cores", "default_threads", "check_threads", "configure_threads"]
