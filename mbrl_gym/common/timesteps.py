"""One rule for "a whole multiple of a time step", shared by environments, data, models and planners.

Steps are seconds held as floats (0.02 / 0.002 is 10.000000000000002), so "whole" allows a relative
error of ``RELATIVE_TOLERANCE``: far above float round-off, far below any step anyone would choose.
"""

from __future__ import annotations

import math

RELATIVE_TOLERANCE = 1e-6


def multiple_of(step_s: float, base_s: float) -> int | None:
    """How many ``base_s`` steps make one ``step_s`` step, or None where that is not a whole number >= 1.

    Args:
        step_s: the longer step in seconds (a control step, a model step, a replanning interval).
        base_s: the step it should be built from, in seconds (the physics step, the data's step).
    """
    if not (math.isfinite(step_s) and math.isfinite(base_s) and step_s > 0 and base_s > 0):
        return None
    ratio = step_s / base_s
    count = round(ratio)
    if count < 1 or abs(ratio - count) > RELATIVE_TOLERANCE * count:
        return None
    return count
