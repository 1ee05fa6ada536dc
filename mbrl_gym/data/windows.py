"""Batches for model training: transitions and contiguous sub-trajectories, optionally subsampled in time.

The one subsampling rule of the package lives here. A model step may span ``k`` control steps
(``subsample=k``): an episode of T control steps has T // k model steps (the remainder is dropped),
observations are taken every k-th step, and the k actions applied in between form a
``[k, action_dim]`` block per model step (``subsample_indices``). ``WindowSet`` keeps the blocks, so
the k controls (and their rewards) that took one observation to the next stay visible; with
``k = 1`` the block has one row. The dynamics models take one action per model step, the block's mean
(``model_actions``), and the planner feeds them the same mean (``LearnedDynamics.action_substeps``).
Windows of H model steps start at every ``stride``-th model step of each episode with H steps left
(``window_starts``); the loader, the trainer's sampler and the test metrics all enumerate them so.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from mbrl_gym.data.episode import Episode


def subsample_indices(n_steps: int, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Where the model steps of an episode are, at k control steps per model step.

    Args:
        n_steps: T, the episode's control steps (it has T + 1 observations).
        k: control steps per model step.

    Returns:
        The observation rows ``[M + 1]`` (0, k, ..., M k) and the control-step blocks ``[M, k]`` of
        each model step, M = T // k (the last ``T % k`` steps belong to no model step).
    """
    if k < 1:
        raise ValueError(f"subsampling factor must be >= 1, got {k}")
    model_steps = n_steps // k
    return np.arange(model_steps + 1) * k, np.arange(model_steps * k).reshape(model_steps, k)


def model_actions(blocks: np.ndarray) -> np.ndarray:
    """The action a dynamics model takes per model step: the mean of its block ``[..., k, A] -> [..., A]``."""
    return blocks.mean(axis=-2)


def window_starts(model_steps: Sequence[int] | np.ndarray, horizon: int, stride: int = 1) -> np.ndarray:
    """Every window of ``horizon`` model steps inside the episodes, as ``[N, 2]`` (episode position, start).

    Episode by episode in the order given, starts ascending; a window starting at model step s reads
    observations s..s+H and actions s..s+H-1. Episodes shorter than the horizon give none.

    Args:
        model_steps: each episode's number of model steps (actions).
        horizon: H, model steps per window.
        stride: model steps between consecutive starts within an episode.
    """
    rows = [
        np.stack([np.full(len(starts), position), starts], axis=1)
        for position, steps in enumerate(model_steps)
        for starts in [np.arange(0, int(steps) - horizon + 1, stride)]
    ]
    return np.concatenate(rows).astype(np.int64) if rows else np.zeros((0, 2), np.int64)


def concat_offsets(model_steps: Sequence[int] | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Where each episode begins once all are concatenated: in the observations (M_i + 1 rows each)
    and in the steps (M_i rows each)."""
    steps = np.asarray(model_steps, dtype=np.int64)
    starts = np.zeros(1, np.int64)
    return np.concatenate([starts, np.cumsum(steps + 1)[:-1]]), np.concatenate([starts, np.cumsum(steps)[:-1]])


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

    @property
    def model_actions(self) -> np.ndarray:
        """``[B, H, action_dim]``: the action a dynamics model takes per model step (each block's mean)."""
        return model_actions(self.actions)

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

    @property
    def model_actions(self) -> np.ndarray:
        """``[N, action_dim]``: the action a dynamics model takes per model step (each block's mean)."""
        return model_actions(self.actions)


class WindowSet:
    """Every sub-trajectory of ``horizon`` model steps of some episodes, gathered on demand.

    The episodes are subsampled to the model step and concatenated once; ``get`` and ``sample``
    gather windows by index, so the set itself costs one copy of the data however many windows
    overlap.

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
        layout = [subsample_indices(len(e), self.subsample) for e in episodes]
        step_keys, obs_keys = _common_info_keys(episodes)

        def per_observation(arrays: Sequence[np.ndarray]) -> np.ndarray:
            return np.concatenate([np.asarray(a)[rows] for a, (rows, _) in zip(arrays, layout, strict=True)])

        def per_step(arrays: Sequence[np.ndarray], last: bool = False) -> np.ndarray:
            # Flags belong to a model step's last control step; everything else keeps its k rows.
            blocks = [b[:, -1] if last else b for _, b in layout]
            return np.concatenate([np.asarray(a)[b] for a, b in zip(arrays, blocks, strict=True)])

        self._obs = per_observation([e.observations for e in episodes])
        self._actions = per_step([e.actions for e in episodes])
        self._rewards = per_step([e.rewards for e in episodes])
        self._terminations = per_step([e.terminations for e in episodes], last=True)
        self._truncations = per_step([e.truncations for e in episodes], last=True)
        self._step_infos = {key: per_step([e.infos[key] for e in episodes]) for key in step_keys}
        self._obs_infos = {key: per_observation([e.infos[key] for e in episodes]) for key in obs_keys}
        model_steps = np.array([len(blocks) for _, blocks in layout])
        self._obs_offset, self._step_offset = concat_offsets(model_steps)
        self._episode_ids = np.array([-1 if e.id is None else e.id for e in episodes])
        self._snapshots = np.array([-1 if e.snapshot is None else e.snapshot for e in episodes])
        self._index = window_starts(model_steps, self.horizon, self.stride)
        if len(self._index) == 0:
            raise ValueError(
                f"no window of {self.horizon} model steps fits: the longest episode has {int(model_steps.max())} "
                f"model steps (subsample={self.subsample}); use a shorter horizon or less subsampling"
            )

    def __len__(self) -> int:
        return len(self._index)

    def get(self, rows: np.ndarray | Sequence[int] | slice) -> Windows:
        """The windows at ``rows`` (indices into this set)."""
        index = self._index[rows]
        position, start = index[:, 0], index[:, 1]
        obs_idx = self._obs_offset[position][:, None] + start[:, None] + np.arange(self.horizon + 1)
        step_idx = self._step_offset[position][:, None] + start[:, None] + np.arange(self.horizon)
        return Windows(
            observations=self._obs[obs_idx],
            actions=self._actions[step_idx],
            rewards=self._rewards[step_idx],
            terminations=self._terminations[step_idx],
            truncations=self._truncations[step_idx],
            infos={key: value[step_idx] for key, value in self._step_infos.items()},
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


def _common_info_keys(episodes: Sequence[Episode]) -> tuple[list[str], list[str]]:
    """The info entries every episode has: per step (length T) and per observation (T + 1)."""
    keys = set(episodes[0].infos)
    for e in episodes[1:]:
        keys &= set(e.infos)
    step_keys, obs_keys = [], []
    for key in sorted(keys):
        kinds = {len(e.infos[key]) - len(e) for e in episodes}
        if kinds == {0}:
            step_keys.append(key)
        elif kinds == {1}:
            obs_keys.append(key)
    return step_keys, obs_keys
