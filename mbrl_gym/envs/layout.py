"""Where each dm_control observation entry lives in the flat observation vector."""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from typing import Any

import numpy as np


class ObservationLayout(Mapping[str, slice]):
    """An ordered map from observation key to its slice of the flat vector.

    The order is dm_control's own (the order of ``task.get_observation``), not alphabetical, and
    scalar entries take one slot, so ``layout["velocity"]`` finds the velocities without magic
    numbers::

        velocity = obs[..., layout["velocity"]]
    """

    def __init__(self, sizes: Mapping[str, int] | list[tuple[str, int]]):
        items = list(sizes.items()) if isinstance(sizes, Mapping) else list(sizes)
        self._slices: dict[str, slice] = {}
        start = 0
        for key, size in items:
            if size < 1:
                raise ValueError(f"observation entry {key!r} has size {size}")
            self._slices[key] = slice(start, start + int(size))
            start += int(size)
        self.dim = start

    @classmethod
    def from_spec(cls, observation_spec: Mapping[str, Any]) -> ObservationLayout:
        """Build from a dm_env observation spec (an ordered dict of array specs)."""
        return cls([(k, max(1, int(np.prod(s.shape)))) for k, s in observation_spec.items()])

    def __getitem__(self, key: str) -> slice:
        try:
            return self._slices[key]
        except KeyError:
            raise KeyError(f"no observation entry {key!r}; entries are {list(self._slices)}") from None

    def __iter__(self) -> Iterator[str]:
        return iter(self._slices)

    def __len__(self) -> int:
        return len(self._slices)

    def sizes(self) -> dict[str, int]:
        return {k: s.stop - s.start for k, s in self._slices.items()}

    def flatten(self, observation: Mapping[str, Any], out: np.ndarray | None = None) -> np.ndarray:
        """Concatenate a dm_control observation dict into one float64 vector in layout order."""
        out = np.empty(self.dim, dtype=np.float64) if out is None else out
        for key, sl in self._slices.items():
            out[sl] = np.asarray(observation[key], dtype=np.float64).reshape(-1)
        return out

    def __repr__(self) -> str:
        body = ", ".join(f"{k}={s.start}:{s.stop}" for k, s in self._slices.items())
        return f"ObservationLayout({body})"

    def __eq__(self, other: object) -> bool:
        return isinstance(other, ObservationLayout) and self.sizes() == other.sizes() and list(self) == list(other)

    def __hash__(self) -> int:
        return hash(tuple(self.sizes().items()))
