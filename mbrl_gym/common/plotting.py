"""Figures written the same way everywhere: matplotlib's Agg backend, PNG, atomically."""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

import numpy as np

from mbrl_gym.common.io import atomic_write_bytes


def pyplot() -> Any:
    """``matplotlib.pyplot`` on the Agg backend (no display needed), imported on first use."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig: Any, path: str | Path, dpi: int = 110) -> Path:
    """Write ``fig`` as PNG to ``path`` atomically (a reader never sees half a file) and close it."""
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=dpi)
    pyplot().close(fig)
    atomic_write_bytes(path, buffer.getvalue())
    return Path(path)


def draw_percentile_range(ax: Any, x: Any, low: Any, high: Any, **style: Any) -> None:
    """Vertical bars with caps from ``low`` to ``high`` at ``x`` (e.g. the 20th to 80th percentile).

    Drawn around the range's own midpoint, not around a mean: a mean can lie outside its 20-80
    percentile range (17 episodes at 980 and 3 at 0 have p20 = 980 and mean 833), where matplotlib's
    ``errorbar(mean, yerr=...)`` would need negative error lengths and refuse.
    """
    low, high = np.asarray(low, dtype=float), np.asarray(high, dtype=float)
    ax.errorbar(x, (low + high) / 2, yerr=(high - low) / 2, fmt="none", capsize=4, **style)
