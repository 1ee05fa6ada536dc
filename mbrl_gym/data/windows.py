"""Batches for model training: transitions and contiguous sub-trajectories, optionally subsampled in time.

A model step may span ``k`` control steps (``subsample=k``): observations are taken every k-th step and
the k actions applied in between are kept as a ``[k, action_dim]`` block per model step, so a model (and
the planner using it) sees exactly the controls that took one observation to the next. With ``k = 1``
the block has one row. A model that takes one action per step can use ``actions[..., 0, :]`` (the
zero-order hold a planner replanning every model step applies) or flatten the block to ``k * action_dim``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from mbrl_gym.data.episode import Episode


@dataclass
class Windows:
    """B sub-trajectories of H model steps (H + 1 observations), each inside one episode.

    Attributes:
        observations: ``[B, H + 1, obs_dim]``.
        actions: ``[B, H, k, action_dim]``, the k control-step actions of each model step.
        rewards: ``[B, H, k]``, the reward of each of those control steps.
        terminations, truncations: ``[B, H]``, the flags of each model step's last control step.
        infos: per-step info entries (e.g. ``dense_reward``, ``task_reward``) as ``[B, H, k, ...]``.
        obs_infos: per-observation info entries (e.g. ``state``, the simulator state) as ``[B, H + 1, ...]``.
        episode_ids: ``[B]`` dataset episode ids.
        starts: ``[B]`` index of the first observation in model steps (control step ``starts * k``).
        snapshots: ``[B]`` snapshot index of each episode, -1 where unknown.
    """

    observations: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    terminations: np.ndarray
    truncations: np.ndarray
    infos: dict[str, np.ndarray]
    obs_infos: dict[str, np.ndarray]
    episode_ids: np.ndarray
    starts: np.ndarray
    snapshots: np.ndarray

    def __len__(self) -> int:
        return len(self.observations)

    @property
    def states(self) -> np.ndarray | None:
        """Simulator states ``[B, H + 1, state_size]`` where the dataset has them."""
        return self.obs_infos.get("state")

    def to_torch(self, device: str = "cpu", dtype=None) -> dict:
        """The arrays as torch tensors (floating ones as ``dtype``, default float32), keyed by field name;
        info entries as ``infos/<key>`` and ``obs_infos/<key>``."""
        import torch

        dtype = torch.float32 if dtype is None else dtype
        arrays = {k: v for k, v in vars(self).items() if k not in ("infos", "obs_infos")}
        arrays.update({f"infos/{k}": v for k, v in self.infos.items()})
        arrays.update({f"obs_infos/{k}": v for k, v in self.obs_infos.items()})
        out = {}
        for key, value in arrays.items():
            tensor = torch.as_tensor(value, device=device)
            out[key] = tensor.to(dtype) if tensor.is_floating_point() else tensor
        return out


@dataclass
class Transitions:
    """N single model steps (``obs -> next_obs`` under a ``[k, action_dim]`` action block).

    Attributes:
        observations, next_observations: ``[N, obs_dim]``.
        actions: ``[N, k, action_dim]``.
        rewards: ``[N, k]``.
        terminations, truncations: ``[N]``.
        infos: per-step info entries ``[N, k, ...]``.
        obs_infos, next_obs_infos: per-observation info entries at the observation and the next one.
        episode_ids, steps, snapshots: ``[N]``: episode id, model step within it, snapshot (-1 unknown).
    """

    observations: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    next_observations: np.ndarray
    terminations: np.ndarray
    truncations: np.ndarray
    infos: dict[str, np.ndarray] = field(default_factory=dict)
    obs_infos: dict[str, np.ndarray] = field(default_factory=dict)
    next_obs_infos: dict[str, np.ndarray] = field(default_factory=dict)
    episode_ids: np.ndarray | None = None
    steps: np.ndarray | None = None
    snapshots: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.observations)

    @property
    def states(self) -> np.ndarray | None:
        return self.obs_infos.get("state")

    @property
    def next_states(self) -> np.ndarray | None:
        return self.next_obs_infos.get("state")


class WindowSet:
    """Every sub-trajectory of ``horizon`` model steps of some episodes, gathered on demand.

    The episodes are concatenated once; ``get`` and ``sample`` gather windows by index, so the
    set itself costs one copy of the data however many windows overlap.

    Args:
        episodes: the episodes.
        horizon: H, model steps per window (H + 1 observations); a multi-step loss's horizon.
        subsample: k, control steps per model step (model time step = k x the data's control step).
        stride: model steps between the starts of consecutive windows of an episode.
    """

    def __init__(self, episodes: Sequence[Episode], horizon: int, subsample: int = 1, stride: int = 1):
        for name, value in (("horizon", horizon), ("subsample", subsample), ("stride", stride)):
            if not isinstance(value, (int, np.integer)) or value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        if not episodes:
            raise ValueError("no episodes to take windows from")
        self.horizon, self.subsample, self.stride = int(horizon), int(subsample), int(stride)
        k = self.subsample
        self._obs = np.concatenate([e.observations for e in episodes])
        self._actions = np.concatenate([e.actions for e in episodes])
        self._rewards = np.concatenate([e.rewards for e in episodes])
        self._terminations = np.concatenate([e.terminations for e in episodes])
        self._truncations = np.concatenate([e.truncations for e in episodes])
        lengths = np.array([len(e) for e in episodes])
        self._obs_offset = np.concatenate([[0], np.cumsum(lengths + 1)[:-1]])
        self._act_offset = np.concatenate([[0], np.cumsum(lengths)[:-1]])
        self._step_infos, self._obs_infos = _common_infos(episodes)
        self._episode_ids = np.array([-1 if e.id is None else e.id for e in episodes])
        self._snapshots = np.array([-1 if e.snapshot is None else e.snapshot for e in episodes])
        rows = []
        for position, length in enumerate(lengths):
            model_steps = int(length) // k
            starts = np.arange(0, model_steps - self.horizon + 1, self.stride)
            rows.append(np.stack([np.full(len(starts), position), starts], axis=1))
        self._index = np.concatenate(rows).astype(np.int64) if rows else np.zeros((0, 2), np.int64)
        if len(self._index) == 0:
            longest = int(lengths.max()) // k
            raise ValueError(
                f"no window of {self.horizon} model steps fits: the longest episode has {longest} model steps "
                f"(subsample={k}); use a shorter horizon or less subsampling"
            )

    def __len__(self) -> int:
        return len(self._index)

    def get(self, rows: np.ndarray | Sequence[int] | slice) -> Windows:
        """The windows at ``rows`` (indices into this set)."""
        index = self._index[rows]
        position, start = index[:, 0], index[:, 1]
        h, k = self.horizon, self.subsample
        obs_idx = self._obs_offset[position][:, None] + (start[:, None] + np.arange(h + 1)) * k
        act_idx = (
            self._act_offset[position][:, None, None]
            + (start[:, None, None] + np.arange(h)[None, :, None]) * k
            + np.arange(k)[None, None, :]
        )
        last = act_idx[..., -1]
        return Windows(
            observations=self._obs[obs_idx],
            actions=self._actions[act_idx],
            rewards=self._rewards[act_idx],
            terminations=self._terminations[last],
            truncations=self._truncations[last],
            infos={key: value[act_idx] for key, value in self._step_infos.items()},
            obs_infos={key: value[obs_idx] for key, value in self._obs_infos.items()},
            episode_ids=self._episode_ids[position],
            starts=start.copy(),
            snapshots=self._snapshots[position],
        )

    def all(self) -> Windows:
        return self.get(slice(None))

    def sample(self, batch_size: int, rng: np.random.Generator | int | None = None, replace: bool = True) -> Windows:
        """``batch_size`` windows drawn uniformly (``rng``: a Generator or a seed)."""
        rng = np.random.default_rng(rng)
        return self.get(rng.choice(len(self), size=batch_size, replace=replace))


def windows_to_transitions(windows: Windows) -> Transitions:
    """One-step windows as transitions."""
    if windows.observations.shape[1] != 2:
        raise ValueError("transitions come from windows of one model step")
    return Transitions(
        observations=windows.observations[:, 0],
        actions=windows.actions[:, 0],
        rewards=windows.rewards[:, 0],
        next_observations=windows.observations[:, 1],
        terminations=windows.terminations[:, 0],
        truncations=windows.truncations[:, 0],
        infos={key: value[:, 0] for key, value in windows.infos.items()},
        obs_infos={key: value[:, 0] for key, value in windows.obs_infos.items()},
        next_obs_infos={key: value[:, 1] for key, value in windows.obs_infos.items()},
        episode_ids=windows.episode_ids,
        steps=windows.starts,
        snapshots=windows.snapshots,
    )


def _common_infos(episodes: Sequence[Episode]) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Info entries every episode has, concatenated: per step (length T) and per observation (T + 1)."""
    step_infos, obs_infos = {}, {}
    keys = set(episodes[0].infos)
    for e in episodes[1:]:
        keys &= set(e.infos)
    for key in sorted(keys):
        kinds = {len(e.infos[key]) - len(e) for e in episodes}
        if kinds == {0}:
            step_infos[key] = np.concatenate([e.infos[key] for e in episodes])
        elif kinds == {1}:
            obs_infos[key] = np.concatenate([e.infos[key] for e in episodes])
    return step_infos, obs_infos
