"""Array math written once for NumPy arrays and torch tensors.

Rewards are evaluated by the environment on NumPy observations and by the planner on batched torch
tensors. Writing each formula against the namespace returned by ``namespace`` keeps one copy of
every formula, so the two can never drift apart.
"""

from __future__ import annotations

import math
import sys
from types import ModuleType
from typing import TYPE_CHECKING, Any, Union

import numpy as np

if TYPE_CHECKING:
    import torch
    from typing_extensions import TypeIs  # typing.TypeIs from Python 3.13; only read by type checkers

Array = Union[np.ndarray, "torch.Tensor"]


def is_tensor(x: Any) -> TypeIs[torch.Tensor]:
    """True for a torch tensor. Never imports torch: without it loaded no tensor can exist."""
    torch = sys.modules.get("torch")
    return torch is not None and isinstance(x, torch.Tensor)


def namespace(*arrays: Any) -> ModuleType:
    """Return ``torch`` if any argument is a tensor, else ``numpy``."""
    return sys.modules["torch"] if any(is_tensor(a) for a in arrays) else np


def clip(x: Array, low: float, high: float) -> Array:
    return x.clamp(low, high) if is_tensor(x) else np.clip(x, low, high)


def _sigmoid(d: Array, value_at_1: float, kind: str) -> Array:
    """A bump that is 1 at ``d == 0`` and ``value_at_1`` at ``|d| == 1`` (dm_control's shapes)."""
    xp = namespace(d)
    if kind in ("cosine", "linear", "quadratic"):
        if not 0 <= value_at_1 < 1:
            raise ValueError(f"value_at_margin must be in [0, 1) for {kind!r}, got {value_at_1}")
    elif not 0 < value_at_1 < 1:
        raise ValueError(f"value_at_margin must be in (0, 1) for {kind!r}, got {value_at_1}")
    if kind == "gaussian":
        return xp.exp(-0.5 * (d * math.sqrt(-2.0 * math.log(value_at_1))) ** 2)
    if kind == "hyperbolic":
        return 1.0 / xp.cosh(d * math.acosh(1.0 / value_at_1))
    if kind == "long_tail":
        return 1.0 / ((d * math.sqrt(1.0 / value_at_1 - 1.0)) ** 2 + 1.0)
    if kind == "reciprocal":
        return 1.0 / (xp.abs(d) * (1.0 / value_at_1 - 1.0) + 1.0)
    if kind == "tanh_squared":
        return 1.0 - xp.tanh(d * math.atanh(math.sqrt(1.0 - value_at_1))) ** 2
    if kind == "cosine":
        s = d * (math.acos(2.0 * value_at_1 - 1.0) / math.pi)
        with np.errstate(invalid="ignore"):  # cos(inf) outside the bump is masked below
            return xp.where(xp.abs(s) < 1, (1.0 + xp.cos(math.pi * s)) / 2.0, xp.zeros_like(s))
    if kind == "linear":
        s = d * (1.0 - value_at_1)
        return xp.where(xp.abs(s) < 1, 1.0 - s, xp.zeros_like(s))
    if kind == "quadratic":
        s = d * math.sqrt(1.0 - value_at_1)
        return xp.where(xp.abs(s) < 1, 1.0 - s**2, xp.zeros_like(s))
    raise ValueError(f"unknown sigmoid {kind!r}")


def tolerance(
    x: Array,
    bounds: tuple[float, float] = (0.0, 0.0),
    margin: float = 0.0,
    sigmoid: str = "gaussian",
    value_at_margin: float = 0.1,
) -> Array:
    """1 where ``low <= x <= high``, falling off with the distance to the nearest bound outside.

    The same function as ``dm_control.utils.rewards.tolerance`` (so rewards built on it match
    dm_control's to rounding), evaluable on NumPy arrays and on torch tensors of any shape.

    Args:
        x: values, any shape.
        bounds: inclusive target interval ``(low, high)``; either end may be infinite.
        margin: distance outside ``bounds`` at which the output equals ``value_at_margin``;
            0 makes the output a 0/1 indicator.
        sigmoid: shape of the fall-off (``gaussian``, ``linear``, ``quadratic``, ``long_tail``,
            ``hyperbolic``, ``reciprocal``, ``cosine``, ``tanh_squared``).
        value_at_margin: output at distance ``margin`` from the interval.
    """
    low, high = bounds
    if low > high:
        raise ValueError(f"tolerance bounds must satisfy low <= high, got {bounds}")
    if margin < 0:
        raise ValueError(f"tolerance margin must be >= 0, got {margin}")
    xp = namespace(x)
    inside = (x >= low) & (x <= high)
    one = xp.ones_like(x) if xp is not np else np.ones_like(x, dtype=np.float64)
    if margin == 0:
        return xp.where(inside, one, xp.zeros_like(one))
    distance = xp.where(x < low, low - x, x - high) / margin
    return xp.where(inside, one, _sigmoid(distance, value_at_margin, sigmoid))


def amin(x: Array, axis: int = -1) -> Array:
    """Minimum along ``axis`` (torch's ``min(dim)`` returns a tuple, ``amin`` does not)."""
    return x.amin(axis) if is_tensor(x) else x.min(axis)


def norm(x: Array, axis: int = -1) -> Array:
    """Euclidean norm along ``axis``."""
    xp = namespace(x)
    return xp.sqrt((x * x).sum(axis))
