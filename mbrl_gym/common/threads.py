"""How many threads a job uses: one policy for torch, OpenMP/BLAS and MuJoCo's rollout pool.

Every long job (the collection agent, model training, planning with a learned model or the simulator) takes
``n_threads``; ``None`` means ``default_threads``. The policy, from the measurements in docs/benchmarks.md
("Threads"):

- Half the cores this process may use, at least one (``OMP_NUM_THREADS``, where set, wins). On a 2-core
  machine a job on 2 threads is at most 1.5x faster alone than on 1, but beside a second busy job its OpenMP
  threads spin waiting for each other and it runs 19-35x slower; on 1 thread two jobs side by side each keep
  80-100% of their speed alone.
- OpenMP threads sleep while they wait (``OMP_WAIT_POLICY=PASSIVE``, set by ``prefer_passive_waits`` at
  ``import mbrl_gym`` unless the user chose a policy or torch was imported first), so that a job given more
  threads than it has free cores slows down by 1.1-1.5x instead of collapsing.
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


def configured_threads() -> int | None:
    """``OMP_NUM_THREADS`` where it is set to a positive integer, else None."""
    configured = os.environ.get("OMP_NUM_THREADS", "").strip()
    return int(configured) if configured.isdigit() and int(configured) >= 1 else None


def default_threads() -> int:
    """The thread count a job uses when none is given: ``OMP_NUM_THREADS`` where it is set to a positive
    integer, else half the cores this process may use (at least 1)."""
    return configured_threads() or max(1, available_cores() // 2)


def prefer_passive_waits() -> bool:
    """Make OpenMP threads sleep rather than spin while they wait, where that can still take effect.

    OpenMP reads ``OMP_WAIT_POLICY`` once, when torch loads it: this sets it to ``PASSIVE`` unless the user set
    a policy or torch is already imported. Returns whether the policy in force is passive.
    """
    import sys

    if "OMP_WAIT_POLICY" not in os.environ and "torch" not in sys.modules:
        os.environ["OMP_WAIT_POLICY"] = "PASSIVE"
    return os.environ.get("OMP_WAIT_POLICY", "").upper() == "PASSIVE"


def check_threads(n_threads: object, what: str = "n_threads") -> int | None:
    """``n_threads`` as an int (None stays None); a clear ``ValueError`` for anything but a positive integer."""
    if n_threads is None:
        return None
    if isinstance(n_threads, bool) or not isinstance(n_threads, int) or n_threads < 1:
        raise ValueError(f"{what} must be a positive integer (or None for the default), got {n_threads!r}")
    return n_threads


def configure_threads(n_threads: int | None = None) -> int:
    """Limit this process to ``n_threads`` compute threads (default ``default_threads``); returns the count.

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


__all__ = [
    "available_cores",
    "configured_threads",
    "default_threads",
    "prefer_passive_waits",
    "check_threads",
    "configure_threads",
]
