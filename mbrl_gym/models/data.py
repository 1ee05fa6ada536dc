"""Episodes at the model's time step, and the fixed-length windows training and testing read."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import torch

if TYPE_CHECKING:
    from mbrl_gym.data.loader import EpisodeDataset


@dataclass
class Trajectories:
    """Whole episodes: ``observations[i]`` ``[T_i + 1, O]`` and ``actions[i]`` ``[T_i, A]``.

    Attributes:
        dt: seconds between consecutive observations.
    """

    observations: list[np.ndarray]
    actions: list[np.ndarray]
    dt: float

    def __post_init__(self) -> None:
        if len(self.observations) != len(self.actions):
            raise ValueError(f"{len(self.observations)} observation arrays but {len(self.actions)} action arrays")
        if not self.observations:
            raise ValueError("no episodes")
        obs_dim, action_dim = self.observations[0].shape[-1], self.actions[0].shape[-1]
        for i, (o, a) in enumerate(zip(self.observations, self.actions, strict=True)):
            if o.ndim != 2 or a.ndim != 2 or len(o) != len(a) + 1:
                raise ValueError(
                    f"episode {i}: need observations [T+1, O] and actions [T, A], got {o.shape}, {a.shape}"
                )
            if o.shape[1] != obs_dim or a.shape[1] != action_dim:
                raise ValueError(
                    f"episode {i} has sizes ({o.shape[1]}, {a.shape[1]}), others ({obs_dim}, {action_dim})"
                )
            if not (np.isfinite(o).all() and np.isfinite(a).all()):
                raise ValueError(f"episode {i} contains NaN or inf")

    @classmethod
    def from_episodes(cls, episodes: EpisodeDataset) -> Trajectories:
        """The episodes of a loaded dataset (``mbrl_gym.data.load_episodes``) at its control step."""
        dt = episodes.info.control_dt
        if dt is None:
            raise ValueError(f"dataset {episodes.info.dataset_id} does not record its control step")
        if len(episodes) == 0:
            raise ValueError(f"dataset {episodes.info.dataset_id} selection holds no episodes")
        obs = [np.asarray(e.observations, dtype=np.float32) for e in episodes]
        act = [np.asarray(e.actions, dtype=np.float32) for e in episodes]
        return cls(obs, act, float(dt))

    @property
    def obs_dim(self) -> int:
        return int(self.observations[0].shape[1])

    @property
    def action_dim(self) -> int:
        return int(self.actions[0].shape[1])

    @property
    def n_transitions(self) -> int:
        return sum(len(a) for a in self.actions)

    def subsample(self, k: int) -> Trajectories:
        """The episodes at a k times coarser step: every k-th observation, and for each model step
        the mean of the k actions applied during it (what a planner at the model step executes on
        average when the environment runs at the finer step; see ``Dynamics.action_substeps``)."""
        if k < 1:
            raise ValueError(f"subsampling factor must be >= 1, got {k}")
        if k == 1:
            return self
        obs, act = [], []
        for o, a in zip(self.observations, self.actions, strict=True):
            steps = len(a) // k
            if steps == 0:
                continue
            obs.append(o[: steps * k + 1 : k])
            act.append(a[: steps * k].reshape(steps, k, -1).mean(axis=1))
        return Trajectories(obs, act, self.dt * k)

    def transitions(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """All ``(obs, action, next_obs)`` as float32 tensors ``[N, .]``."""
        obs = np.concatenate([o[:-1] for o in self.observations])
        nxt = np.concatenate([o[1:] for o in self.observations])
        act = np.concatenate(self.actions)
        return torch.from_numpy(obs).float(), torch.from_numpy(act).float(), torch.from_numpy(nxt).float()

    def windows(self, length: int, max_windows: int | None = None, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
        """Contiguous sub-trajectories: observations ``[N, length + 1, O]``, actions ``[N, length, A]``.

        Every start in every episode long enough is used, or ``max_windows`` of them drawn
        without replacement (seeded) when given.
        """
        starts = [(i, s) for i, a in enumerate(self.actions) for s in range(len(a) - length + 1)]
        if not starts:
            raise ValueError(f"no episode has {length} steps for a window of that length")
        if max_windows is not None and len(starts) > max_windows:
            chosen = np.random.default_rng(seed).choice(len(starts), size=max_windows, replace=False)
            starts = [starts[j] for j in np.sort(chosen)]
        obs = np.stack([self.observations[i][s : s + length + 1] for i, s in starts])
        act = np.stack([self.actions[i][s : s + length] for i, s in starts])
        return torch.from_numpy(obs).float(), torch.from_numpy(act).float()
