"""Plans in time: control points at fixed spacing, actions by linear interpolation between them.

A plan over ``horizon_s`` seconds holds ``K = ceil(horizon_s / point_dt)`` control points at times
``0, point_dt, 2 point_dt, ...``. The action at any time t is the linear interpolation of the two
points around t (the last point holds beyond the final one). Interpolation is linear in the
points, so it is one matrix: ``actions[T, A] = W[T, K] @ points[K, A]``, which batches over
particles for free. Because plans live in seconds, the dynamics' step, the environment's control
step and the replan interval can all differ.
"""

from __future__ import annotations

import math
from functools import lru_cache

import torch


def n_steps(duration_s: float, dt: float) -> int:
    """Steps of ``dt`` needed to cover ``duration_s`` (rounding up, tolerant of float error)."""
    return max(1, math.ceil(duration_s / dt - 1e-9))


def interpolation_matrix(times_s: torch.Tensor, point_dt: float, n_points: int) -> torch.Tensor:
    """``W`` [len(times), n_points] with ``W @ points`` the plan's values at ``times_s``."""
    position = (times_s / point_dt).clamp(0, n_points - 1)
    lower = position.floor().long().clamp(max=n_points - 1)
    upper = (lower + 1).clamp(max=n_points - 1)
    frac = position - lower.to(position.dtype)
    weights = torch.zeros(len(times_s), n_points, dtype=times_s.dtype)
    rows = torch.arange(len(times_s))
    weights[rows, lower] += 1 - frac
    weights[rows, upper] += frac
    return weights


class PlanGrid:
    """The time grid of a plan: its control points and the dynamics' steps over the horizon.

    Args:
        horizon_s: planning horizon in seconds.
        point_dt: seconds between control points.
        dynamics_dt: seconds per dynamics step (the rollout resolution).
        action_substeps: the dynamics take the mean action over this many equal parts of each
            step (a model trained on k control steps averaged); 1 samples the plan at step starts.
    """

    def __init__(self, horizon_s: float, point_dt: float, dynamics_dt: float, action_substeps: int = 1):
        if min(horizon_s, point_dt, dynamics_dt) <= 0:
            raise ValueError(
                f"horizon_s, point_dt and dynamics_dt must be positive, got {horizon_s}, {point_dt}, {dynamics_dt}"
            )
        self.horizon_s = float(horizon_s)
        self.point_dt = float(point_dt)
        self.dynamics_dt = float(dynamics_dt)
        self.n_points = n_steps(horizon_s, point_dt)
        self.n_steps = n_steps(horizon_s, dynamics_dt)
        if action_substeps < 1:
            raise ValueError(f"action_substeps must be >= 1, got {action_substeps}")
        self.action_substeps = int(action_substeps)
        # Row j averages the plan at the start of each of the k parts of step j: exactly the mean
        # of the actions an environment at the finer control step executes during that step.
        sub_dt = self.dynamics_dt / self.action_substeps
        starts = torch.arange(self.n_steps, dtype=torch.float64) * self.dynamics_dt
        times = (starts[:, None] + torch.arange(self.action_substeps, dtype=torch.float64) * sub_dt).reshape(-1)
        weights = interpolation_matrix(times, self.point_dt, self.n_points)
        self.rollout_matrix = weights.reshape(self.n_steps, self.action_substeps, -1).mean(1).float()

    def actions(self, points: torch.Tensor) -> torch.Tensor:
        """Actions ``[..., n_steps, A]`` at the dynamics' steps from points ``[..., n_points, A]``."""
        return torch.matmul(self.rollout_matrix.to(points.device, points.dtype), points)

    def at(self, points: torch.Tensor, time_s: float) -> torch.Tensor:
        """The plan's action ``[..., A]`` at ``time_s`` seconds into it."""
        w = interpolation_matrix(torch.tensor([time_s], dtype=torch.float64), self.point_dt, self.n_points)
        return torch.matmul(w[0].to(points.device, points.dtype), points)

    def shifted(self, points: torch.Tensor, delta_s: float) -> torch.Tensor:
        """The plan ``delta_s`` seconds later: points re-sampled at ``t + delta_s`` (the warm start)."""
        return torch.matmul(self._shift_matrix(round(delta_s, 9)).to(points.device, points.dtype), points)

    @lru_cache(maxsize=8)  # noqa: B019  (a grid lives as long as its planner; few distinct shifts)
    def _shift_matrix(self, delta_s: float) -> torch.Tensor:
        times = torch.arange(self.n_points, dtype=torch.float64) * self.point_dt + delta_s
        return interpolation_matrix(times, self.point_dt, self.n_points)

    def __repr__(self) -> str:
        return (
            f"PlanGrid(horizon_s={self.horizon_s:g}, {self.n_points} points every {self.point_dt:g} s, "
            f"{self.n_steps} steps of {self.dynamics_dt:g} s)"
        )
