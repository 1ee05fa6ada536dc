"""When to take policy snapshots during training, and what each one records (``SnapshotInfo``).

Light on purpose (no SB3 or torch at import), so readers of a collection's records need neither."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, fields
from typing import Any, TypeVar

# The default first snapshot comes after this fraction of training: early enough that the dataset holds
# near-random behaviour (the paper's "dataset 0"), late enough that it is one whole training episode or more.
FIRST_SNAPSHOT_FRACTION = 0.02

_S = TypeVar("_S", bound="SnapshotInfo")


@dataclass(frozen=True)
class SnapshotInfo:
    """One saved policy.

    Attributes:
        index: 0, 1, ... in the order taken.
        timestep: environment steps (over all envs) the policy had trained on.
        mean_return: mean undiscounted return of the last ``n_episodes`` finished training episodes
            (SB3's Monitor), NaN if none had finished.
        mean_score: the same as a normalised score, mean of return x 1000 / episode length.
        n_episodes: how many training episodes the means cover.
        path: the ``.zip``, loadable with the algorithm's ``load``.
    """

    index: int
    timestep: int
    mean_return: float
    mean_score: float
    n_episodes: int
    path: str

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls: type[_S], data: dict[str, Any]) -> _S:
        """The record ``to_dict`` wrote; ``ValueError`` naming the missing or unknown fields otherwise."""
        names = [f.name for f in fields(cls)]
        if not isinstance(data, dict) or set(data) != set(names):
            got = sorted(data) if isinstance(data, dict) else type(data).__name__
            raise ValueError(f"a {cls.__name__} record has the fields {names}, got {got}")
        return cls(**data)


def snapshot_schedule(
    total_timesteps: int,
    n_snapshots: int,
    first_timestep: int | None = None,
    granularity: int = 1,
    start: int = 0,
) -> list[int]:
    """Timesteps of ``n_snapshots`` snapshots: the first early, the rest evenly spaced up to the end.

    Args:
        total_timesteps: the timestep training ends at (environment steps over all envs).
        n_snapshots: how many snapshots; the last one is taken at ``total_timesteps``.
        first_timestep: timestep of the first snapshot; default 2% of training (at least one granule).
        granularity: snapshots fall on multiples of this many timesteps after ``start`` (the steps one
            training update covers: ``n_envs``, one training episode x ``n_envs``, or a PPO rollout).
        start: the timestep training starts from.

    Returns:
        Strictly increasing timesteps. ``ValueError`` names the problem where the snapshots do not fit.
    """
    for name, value in (("total_timesteps", total_timesteps), ("n_snapshots", n_snapshots)):
        if not isinstance(value, int) or isinstance(value, bool) or value < 1:
            raise ValueError(f"{name} must be a positive integer, got {value!r}")
    if granularity < 1:
        raise ValueError(f"granularity must be a positive number of timesteps, got {granularity!r}")
    span = total_timesteps - start
    granules = span // granularity
    if granules < n_snapshots:
        raise ValueError(
            f"{n_snapshots} snapshots do not fit in {span} training timesteps: snapshots fall every "
            f"{granularity} timesteps at the finest, so there is room for {granules}; train longer or take fewer"
        )
    if first_timestep is None:
        first = max(1, _round_half_up(FIRST_SNAPSHOT_FRACTION * granules))
    else:
        if first_timestep <= start or first_timestep > total_timesteps:
            raise ValueError(
                f"the first snapshot at timestep {first_timestep} is outside training ({start}, {total_timesteps}]"
            )
        first = math.ceil((first_timestep - start) / granularity)
    if n_snapshots == 1:
        units = [granules]
    else:
        units = [_round_half_up(first + i * (granules - first) / (n_snapshots - 1)) for i in range(n_snapshots)]
    if any(b <= a for a, b in zip(units, units[1:], strict=False)):
        raise ValueError(
            f"{n_snapshots} snapshots between timestep {start + first * granularity} and {total_timesteps} "
            f"at steps of {granularity} timesteps would repeat timesteps; take fewer snapshots or an earlier first"
        )
    return [start + u * granularity for u in units]


def check_snapshot_steps(steps: Sequence[int], granularity: int = 1, start: int = 0) -> list[int]:
    """Validate explicit snapshot timesteps: positive, strictly increasing, on multiples of ``granularity``."""
    steps = [int(s) for s in steps]
    if not steps:
        raise ValueError("snapshot_steps is empty; give at least one timestep")
    if steps[0] <= start or any(b <= a for a, b in zip(steps, steps[1:], strict=False)):
        raise ValueError(f"snapshot timesteps must be strictly increasing and after {start}, got {steps}")
    off = [s for s in steps if (s - start) % granularity]
    if off:
        raise ValueError(
            f"snapshot timesteps {off} do not fall on a training boundary: use multiples of {granularity} "
            "timesteps (one training episode x n_envs for off-policy algorithms, n_steps x n_envs for PPO)"
        )
    return steps


def _round_half_up(x: float) -> int:
    return int(math.floor(x + 0.5))
