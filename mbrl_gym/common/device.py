"""Which torch device a job runs on: one resolver for every ``device`` argument (agent, model training, planning)."""

from __future__ import annotations

import re
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import torch

ACCEPTED = "'auto', 'cpu', 'cuda' or 'cuda:N'"


def resolve_device(device: str | torch.device | None = "auto", what: str = "device") -> torch.device:
    """The ``torch.device`` that ``device`` names, checked against this machine and this torch build.

    Args:
        device: ``"auto"`` (the current CUDA device where torch sees one, else the CPU), ``"cpu"``, ``"cuda"``,
            ``"cuda:N"`` or a ``torch.device``; None means ``"auto"``.
        what: the argument's name in error messages, e.g. ``"--device"`` or ``"TrainingConfig.device"``.

    Returns:
        The device, ``torch.device("cpu")`` or ``torch.device("cuda[:N]")``.

    Raises:
        ValueError: any other name, or a CUDA device this machine cannot give (a CPU-only torch build, no
            visible GPU, or N beyond the GPUs present).
    """
    import torch

    if device is None:
        device = "auto"
    if isinstance(device, torch.device):
        device = str(device)
    if not isinstance(device, str):
        raise ValueError(f"{what} must be {ACCEPTED}, got {device!r}")
    name = device.strip().lower()
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cpu":
        return torch.device("cpu")
    match = re.fullmatch(r"cuda(?::(\d+))?", name)
    if match is None:
        raise ValueError(f"{what} must be {ACCEPTED}, got {device!r}")
    # The fix, in the caller's own terms: a CLI option or a keyword argument.
    fix = f"{what} cpu" if what.startswith("--") else f"{what}='cpu'"
    if not torch.cuda.is_available():
        if torch.version.cuda is None:
            why = f"this torch ({torch.__version__}) is built without CUDA"
        else:
            why = f"torch {torch.__version__} is built with CUDA {torch.version.cuda} but sees no GPU"
        raise ValueError(f"{what}={device!r}: no CUDA device is available: {why}; use {fix}")
    if match.group(1) is not None:
        index, count = int(match.group(1)), torch.cuda.device_count()
        if index >= count:
            raise ValueError(
                f"{what}={device!r}: this machine has {count} CUDA device(s), cuda:0 to cuda:{count - 1}; "
                f"use one of those or {fix}"
            )
        return torch.device("cuda", index)
    return torch.device("cuda")


__all__ = ["resolve_device"]
