"""The arithmetic of a training update: fp32, or bf16 matrix products under autocast.

Under ``bf16`` the ensemble's weights, the optimiser state and the loss stay fp32 (the master
copy); autocast runs the batched matrix products (``baddbmm``/``bmm``) in bfloat16 and everything
else (activations' inputs to the loss, the integrator, the normalisers) in fp32. Validation,
metrics and saved models are always fp32.
"""

from __future__ import annotations

import contextlib
from collections.abc import Sequence
from typing import Literal

import torch

Precision = Literal["fp32", "bf16", "auto"]
ResolvedPrecision = Literal["fp32", "bf16"]

# "auto" picks bf16 only for networks at least this wide: on a CPU with AMX a 5 x [2 x 128] update ran at
# 0.8x fp32 under bf16 autocast (too small to pay for the casts) and 5 x [3 x 256] at 2.2x
# (docs/benchmarks.md, "Training").
AUTO_MIN_WIDTH = 256


def native_bf16(device: torch.device) -> bool:
    """Whether ``device`` multiplies bfloat16 matrices in hardware (a CUDA GPU with bf16, or a CPU with
    AMX or AVX512-BF16); elsewhere bf16 is emulated and slower than fp32."""
    if device.type == "cuda":
        return bool(torch.cuda.is_bf16_supported())
    if device.type == "cpu":
        return bool(torch.cpu._is_amx_tile_supported() or torch.cpu._is_avx512_bf16_supported())
    return False


def resolve_precision(precision: Precision, device: torch.device, hidden_sizes: Sequence[int]) -> ResolvedPrecision:
    """The precision a training runs at: ``fp32``/``bf16`` as given; ``auto`` is bf16 where ``device``
    has native bf16 and the narrowest hidden layer is at least ``AUTO_MIN_WIDTH`` wide, fp32 otherwise.

    Args:
        precision: ``TrainingConfig.precision``.
        device: where the training runs.
        hidden_sizes: the ensemble's hidden layer widths.
    """
    if precision == "auto":
        wide = min(hidden_sizes) >= AUTO_MIN_WIDTH
        return "bf16" if wide and native_bf16(device) else "fp32"
    if precision not in ("fp32", "bf16"):
        raise ValueError(f"precision must be 'fp32', 'bf16' or 'auto', got {precision!r}")
    return precision


def autocast(device: torch.device, precision: ResolvedPrecision) -> contextlib.AbstractContextManager[object]:
    """The context a training step's forward pass runs in: bf16 autocast, or nothing for fp32."""
    if precision == "fp32":
        return contextlib.nullcontext()
    return torch.autocast(device.type, dtype=torch.bfloat16)
