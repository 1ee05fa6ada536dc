"""What produced an artefact: library versions and the machine's kind, recorded with every run's output.

Runs are bit-for-bit reproducible only on the same versions, the same kind of CPU and the same thread count
(docs/results.md, "What is reproducible"), so each artefact records all three.
"""

from __future__ import annotations

import importlib.metadata
import platform
import sys

_DISTRIBUTIONS = (
    "mbrl-gym",
    "stable-baselines3",
    "sb3-contrib",
    "torch",
    "gymnasium",
    "mujoco",
    "dm-control",
    "shimmy",
    "minari",
    "numpy",
    "h5py",
)


def library_versions() -> dict[str, str]:
    """Installed versions of Python and of the packages whose numbers end up in results."""
    out = {"python": platform.python_version()}
    for dist in _DISTRIBUTIONS:
        try:
            out[dist] = importlib.metadata.version(dist)
        except importlib.metadata.PackageNotFoundError:
            out[dist] = "not installed"
    return out


def machine_record() -> dict[str, object]:
    """The CPU model, the cores this process may use and torch's thread count (where torch is loaded)."""
    from mbrl_gym.common.threads import available_cores

    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as handle:
            cpu = next(line.split(":", 1)[1].strip() for line in handle if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    torch = sys.modules.get("torch")
    return {
        "cpu": cpu,
        "cores": available_cores(),
        "torch_threads": torch.get_num_threads() if torch is not None else None,
    }


__all__ = ["library_versions", "machine_record"]
