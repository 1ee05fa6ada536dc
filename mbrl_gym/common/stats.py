"""Summary statistics in the paper's format."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def percentiles(values: Sequence[float]) -> dict[str, float]:
    """Mean, 20th/80th percentiles, min and max (the paper reports mean with 20/80 percentile bands)."""
    array = np.asarray(values, dtype=np.float64)
    if array.size == 0:
        raise ValueError("no values to summarise")
    return {
        "mean": float(array.mean()),
        "p20": float(np.percentile(array, 20)),
        "p80": float(np.percentile(array, 80)),
        "min": float(array.min()),
        "max": float(array.max()),
    }
