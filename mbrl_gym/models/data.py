"""Episodes at the model's time step, and the fixed-length windows training and testing read.

Subsampling and window enumeration follow ``mbrl_gym.data.windows`` (one rule for the loader, the
trainer and the metrics); here the actions of a model step are already reduced to the one action the
model takes (the mean of the step's k control actions).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol, runtime_checkable

import numpy as np
import torch

from mbrl_gym.data.windows import concat_offsets, model_actions, subsample_indices, window_starts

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
        average when the environment runs at the finer step; see ``Dynamics.action_substeps``).
        The rule is ``mbrl_gym.data.windows``'s; episodes shorter than k are dropped."""
        if k < 1:
            raise ValueError(f"subsampling factor must be >= 1, got {k}")
        if k == 1:
            return self
        obs, act = [], []
        for o, a in zip(self.observations, self.actions, strict=True):
            rows, blocks = subsample_indices(len(a), k)
            if len(blocks) == 0:
                continue
            obs.append(o[rows])
            act.append(model_actions(a[blocks]))
        return Trajectories(obs, act, self.dt * k)

    def holdout_blocks(self, block_steps: int, every: int, first_phase: int = 0) -> tuple[Trajectories, Trajectories]:
        """Split off a validation set from within the episodes: ``(train, test)``.

        Each episode is cut into blocks of ``block_steps`` steps and every ``every``-th block is held out
        (episode i starts counting at its block i + ``first_phase``, so the held-out blocks fall at
        different phases of different episodes); the blocks in between stay together as training segments.
        An agent whose data come one episode at a time validates this way on every episode it has, where
        holding out whole episodes would leave it nothing to train on or test with early on. Splitting the
        episodes from ``n`` on with ``first_phase=n`` gives the same segments as splitting them all.

        Raises:
            ValueError: ``block_steps`` or ``every`` below 1 or 2, or no episode long enough for a test block.
        """
        if block_steps < 1 or every < 2:
            raise ValueError(f"need block_steps >= 1 and every >= 2, got block_steps={block_steps}, every={every}")
        parts: dict[bool, tuple[list[np.ndarray], list[np.ndarray]]] = {False: ([], []), True: ([], [])}
        for episode, (o, a) in enumerate(zip(self.observations, self.actions, strict=True)):
            n_blocks = -(-len(a) // block_steps)
            held = [(block + episode + first_phase) % every == 0 for block in range(n_blocks)]
            start = 0
            while start < n_blocks:
                end = start
                while end < n_blocks and held[end] == held[start]:
                    end += 1
                first, last = start * block_steps, min(end * block_steps, len(a))
                parts[held[start]][0].append(o[first : last + 1])
                parts[held[start]][1].append(a[first:last])
                start = end
        if not parts[True][0] or not parts[False][0]:
            raise ValueError(
                f"the episodes ({[len(a) for a in self.actions]} steps) are too short to hold out blocks of "
                f"{block_steps} steps, one in {every}: shorten the blocks or record longer episodes"
            )
        return Trajectories(*parts[False], self.dt), Trajectories(*parts[True], self.dt)

    def window_starts(self, length: int) -> np.ndarray:
        """Every window of ``length`` steps, ``[N, 2]`` (episode, start), as ``data.windows.window_starts``."""
        return window_starts([len(a) for a in self.actions], length)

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
        starts = self.window_starts(length)
        if len(starts) == 0:
            raise ValueError(f"no episode has {length} steps for a window of that length")
        if max_windows is not None and len(starts) > max_windows:
            chosen = np.random.default_rng(seed).choice(len(starts), size=max_windows, replace=False)
            starts = starts[np.sort(chosen)]
        obs = np.stack([self.observations[i][s : s + length + 1] for i, s in starts])
        act = np.stack([self.actions[i][s : s + length] for i, s in starts])
        return torch.from_numpy(obs).float(), torch.from_numpy(act).float()


@runtime_checkable
class WindowSource(Protocol):
    """Where ``train_model`` draws its training windows: ``WindowSampler`` (the default) or e.g.
    ``mbrl_gym.integrations.torchrl.ReplayBufferSampler``.

    A source may also have ``dt``, the seconds per step of its data; ``train_model`` then checks it
    equals the model's (a source is not subsampled to the model's step).
    """

    def sample(
        self, n_members: int, batch: int, horizon: int, generator: torch.Generator
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Windows for one update: observations ``[n_members, batch, horizon + 1, O]`` and actions
        ``[n_members, batch, horizon, A]``, at the model's step.

        Args:
            n_members: E, the ensemble's members (each gets its own windows).
            batch: windows per member.
            horizon: H, model steps per window.
            generator: the trainer's random generator (saved with its state, so a resumed run draws
                what an uninterrupted one would).
        """
        ...


class WindowSampler:
    """Draws contiguous windows from episodes stored as one flat array (no per-window copies kept).

    Args:
        trajectories: the episodes, already at the model's step (``Trajectories.subsample``).
        length: the longest window to be drawn, model steps (the training's multi-step horizon).
        device: where the arrays live and the windows are gathered.
    """

    def __init__(self, trajectories: Trajectories, length: int, device: torch.device):
        steps = [len(a) for a in trajectories.actions]
        index = window_starts(steps, length)
        if len(index) == 0:
            raise ValueError(f"no training episode is {length} model steps long")
        obs_offset, step_offset = concat_offsets(steps)
        position, start = index[:, 0], index[:, 1]
        # A window starting at step s reads observations s..s+length and actions s..s+length-1.
        starts = np.stack([obs_offset[position] + start, step_offset[position] + start], axis=1)
        self.obs = torch.from_numpy(np.concatenate(trajectories.observations)).float().to(device)
        self.act = torch.from_numpy(np.concatenate(trajectories.actions)).float().to(device)
        self.starts = torch.from_numpy(starts).to(device)
        self.length = length
        self.steps_obs = torch.arange(length + 1, device=device)
        self.steps_act = torch.arange(length, device=device)

    def __len__(self) -> int:
        return len(self.starts)

    def sample(
        self, n_members: int, batch: int, horizon: int, generator: torch.Generator
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Windows ``[E, batch, horizon + 1, O]`` / ``[E, batch, horizon, A]``, drawn with replacement
        independently per member (bootstrapped minibatches)."""
        pick = torch.randint(len(self.starts), (n_members, batch), generator=generator, device=self.starts.device)
        start = self.starts[pick]  # [E, batch, 2]
        obs = self.obs[start[..., 0, None] + self.steps_obs[: horizon + 1]]
        act = self.act[start[..., 1, None] + self.steps_act[:horizon]]
        return obs, act


def checked_shares(shares: Sequence[float], what: str) -> np.ndarray:
    """``shares`` as an array, checked to be a split: each finite and > 0, summing to 1 (``what`` names them)."""
    array = np.asarray(shares, dtype=np.float64)
    if len(array) == 0 or not np.isfinite(array).all() or (array <= 0).any() or abs(array.sum() - 1.0) > 1e-9:
        raise ValueError(f"{what} must be > 0 and sum to 1, got {array.tolist()}")
    return array


class MixedWindowSampler:
    """Draws a fixed share of every batch from each of several window sources.

    An agent that starts from a large collected dataset and adds its own episodes one at a time would,
    sampling all windows alike, train on its own data a fraction ``own / (own + dataset)`` of the time:
    a 10 s episode beside 100 episodes is 1%. Mixing gives its own episodes a set share of every update
    (as replay buffers that mix offline and online data do), whatever their count.

    Args:
        sources: the window sources (e.g. one ``WindowSampler`` each), all at the model's step.
        fractions: the share of each batch drawn from each source, > 0, summing to 1. A batch of ``n``
            windows gets ``floor(n * f)`` from each source and the rest one each to the sources with the
            largest remainders (ties: the earlier source), so the split is the same at every update.
    """

    def __init__(self, sources: Sequence[WindowSource], fractions: Sequence[float]):
        if len(sources) != len(fractions) or not sources:
            raise ValueError(f"need one fraction per source, got {len(sources)} sources and {len(fractions)} fractions")
        self.sources, self.fractions = list(sources), checked_shares(fractions, "the fractions")
        self._counts: dict[int, list[int]] = {}  # per batch size: the trainer asks every update for the same one

    def counts(self, batch: int) -> list[int]:
        """Windows drawn from each source in a batch of ``batch`` (they sum to ``batch``)."""
        if batch not in self._counts:
            exact = self.fractions * batch
            counts = np.floor(exact).astype(int)
            order = np.argsort(-(exact - counts), kind="stable")
            counts[order[: batch - int(counts.sum())]] += 1
            self._counts[batch] = [int(c) for c in counts]
        return self._counts[batch]

    def sample(
        self, n_members: int, batch: int, horizon: int, generator: torch.Generator
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Windows ``[E, batch, horizon + 1, O]`` / ``[E, batch, horizon, A]``: each source's share, in the
        sources' order along the batch (the loss averages over the batch, so the order does not matter)."""
        parts = [
            source.sample(n_members, count, horizon, generator)
            for source, count in zip(self.sources, self.counts(batch), strict=True)
            if count > 0
        ]
        return torch.cat([obs for obs, _ in parts], dim=1), torch.cat([act for _, act in parts], dim=1)


def mixed_training(
    groups: Sequence[tuple[Trajectories, Trajectories | None, float]],
    horizon: int,
    device: torch.device,
    substeps: int = 1,
) -> tuple[MixedWindowSampler, list[tuple[Trajectories, float]]]:
    """Train on several groups of episodes at set shares, and validate on them weighted alike.

    Args:
        groups: per group its training trajectories, its held-out ones (None: nothing held out) and its share
            of every batch (the shares > 0, summing to 1).
        horizon: the windows' length in model steps (``TrainingConfig.multi_step_horizon``).
        device: where the windows are drawn.
        substeps: data steps per model step (the trajectories are subsampled to the model's step).

    Returns:
        The ``MixedWindowSampler`` and the ``Trainer``'s ``test_shares``: each held-out group weighted by its
        share, renormalised over the groups that hold data out. Pooled, the larger group's held-out episodes
        would outvote the other's and keep the model that ignores it.
    """
    shares = [share for _, _, share in groups]
    sampler = MixedWindowSampler(
        [WindowSampler(train.subsample(substeps), horizon, device) for train, _, _ in groups], shares
    )
    tests = [(test, share) for _, test, share in groups if test is not None]
    if not tests:
        raise ValueError("no group holds data out to validate on")
    total = sum(share for _, share in tests)
    return sampler, [(test, share / total) for test, share in tests]
