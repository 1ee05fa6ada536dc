"""One recorded episode as NumPy arrays, built step by step (``EpisodeRecorder``), and its round trips through
``.npz`` and Minari buffers."""

from __future__ import annotations

import io
import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np


@dataclass
class Episode:
    """An episode of T steps in Minari's convention (one more observation than actions).

    Attributes:
        observations: ``[T + 1, obs_dim]``; ``observations[t]`` is seen before ``actions[t]``, the last
            is the observation after the last step (the true terminal observation).
        actions: ``[T, action_dim]``, in the environment's action units.
        rewards: ``[T]``, the environment's reward of each step, r_t = f(x_{t+1}, u_t).
        terminations, truncations: ``[T]`` bool, Gymnasium's flags of each step.
        infos: per-step arrays, each of length T (per step, like rewards) or T + 1 (per observation,
            like the simulator ``state``).
        id: the episode's index in its dataset (None before it is stored).
        seed: the environment's reset seed, where known.
        snapshot: index of the policy snapshot that acted, None for data not from a snapshot.
        snapshot_step: training timesteps of that snapshot.
        metadata: other per-episode scalars (scores, wall time).
    """

    observations: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    terminations: np.ndarray
    truncations: np.ndarray
    infos: dict[str, np.ndarray] = field(default_factory=dict)
    id: int | None = None
    seed: int | None = None
    snapshot: int | None = None
    snapshot_step: int | None = None
    metadata: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        steps = len(self.actions)
        if len(self.observations) != steps + 1:
            raise ValueError(
                f"an episode of {steps} actions needs {steps + 1} observations, got {len(self.observations)}"
            )
        for name in ("rewards", "terminations", "truncations"):
            if len(getattr(self, name)) != steps:
                raise ValueError(f"an episode of {steps} actions needs {steps} {name}, got {len(getattr(self, name))}")

    def __len__(self) -> int:
        return len(self.actions)

    @property
    def states(self) -> np.ndarray | None:
        """Simulator states ``[T + 1, state_size]`` (``DMCEnv.get_state`` at each observation), if stored."""
        return self.infos.get("state")

    # -- .npz chunks (collection writes one per episode, atomically) ---------------------------------

    def to_npz_bytes(self) -> bytes:
        arrays: dict[str, Any] = {
            "observations": self.observations,
            "actions": self.actions,
            "rewards": self.rewards,
            "terminations": self.terminations,
            "truncations": self.truncations,
        }
        arrays.update({f"info/{key}": value for key, value in self.infos.items()})
        header = {
            "id": self.id,
            "seed": self.seed,
            "snapshot": self.snapshot,
            "snapshot_step": self.snapshot_step,
            "metadata": self.metadata,
        }
        arrays["header"] = np.frombuffer(json.dumps(header).encode(), dtype=np.uint8)
        buffer = io.BytesIO()
        np.savez(buffer, **arrays)
        return buffer.getvalue()

    @classmethod
    def from_npz(cls, path: str | Path) -> Episode:
        try:
            with np.load(path, allow_pickle=False) as data:
                arrays = {key: data[key] for key in data.files}
        except (OSError, ValueError, EOFError) as error:
            raise ValueError(f"{path} is not a readable episode file ({error}); delete it to record it again") from None
        try:
            header = json.loads(arrays.pop("header").tobytes().decode())
            infos = {key[len("info/") :]: arrays.pop(key) for key in list(arrays) if key.startswith("info/")}
            return cls(infos=infos, **arrays, **header)
        except (KeyError, TypeError, ValueError) as error:
            raise ValueError(f"{path} is not an episode file ({error}); delete it to record it again") from None

    # -- Minari ---------------------------------------------------------------------------------------

    def to_buffer(self):
        """A Minari ``EpisodeBuffer`` of this episode (infos stored as arrays)."""
        from minari.data_collector.episode_buffer import EpisodeBuffer

        return EpisodeBuffer(
            seed=self.seed,
            observations=self.observations,
            actions=self.actions,
            rewards=self.rewards,
            terminations=self.terminations,
            truncations=self.truncations,
            infos=dict(self.infos) if self.infos else None,
        )


class EpisodeRecorder:
    """Builds an ``Episode`` as a loop steps its environment, so every loop that keeps what it did (collection,
    evaluation, the agent's own episodes) stores it the same way.

    Args:
        observation: the observation after reset.
        info_keys: the per-step info entries to keep as ``infos`` (a step without one gets NaN); None keeps
            every float entry whose key ends in ``_reward`` (dm_control's ``task_reward``, ``dense_reward``)
            that every step reported.
        state: the simulator state at ``observation`` (``DMCEnv.get_state``), to keep one per observation as
            ``infos["state"]``; None keeps none.
    """

    def __init__(self, observation: np.ndarray, info_keys: Sequence[str] | None = None, state: Any = None):
        self.info_keys = None if info_keys is None else tuple(info_keys)
        self._observations = [np.asarray(observation)]
        self._actions: list[np.ndarray] = []
        self._rewards: list[float] = []
        self._terminations: list[bool] = []
        self._truncations: list[bool] = []
        self._infos: dict[str, list[float]] = {key: [] for key in self.info_keys or ()}
        self._states = None if state is None else [np.asarray(state)]

    def __len__(self) -> int:
        return len(self._actions)

    def step(
        self,
        action: np.ndarray,
        reward: float,
        observation: np.ndarray,
        terminated: bool,
        truncated: bool,
        info: Mapping[str, Any] | None = None,
        state: Any = None,
    ) -> None:
        """Keep one step: the ``action`` taken, its ``reward``, the ``observation`` after it (at an episode's
        end the true terminal one, not a vectorised env's reset), Gymnasium's two flags, the step's ``info``
        and, where the recorder keeps states, the simulator ``state`` after it."""
        info = info or {}
        self._actions.append(np.asarray(action, dtype=np.float32))
        self._rewards.append(float(reward))
        self._observations.append(np.asarray(observation))
        self._terminations.append(bool(terminated))
        self._truncations.append(bool(truncated))
        if self.info_keys is not None:
            for key in self.info_keys:
                self._infos[key].append(float(info.get(key, np.nan)))
        else:
            for key, value in info.items():
                if isinstance(value, float) and key.endswith("_reward"):
                    self._infos.setdefault(key, []).append(value)
        if self._states is not None:
            if state is None:
                raise ValueError("this recorder keeps simulator states: pass the state after every step")
            self._states.append(np.asarray(state))

    def episode(self, **fields: Any) -> Episode:
        """The steps so far as an ``Episode``; ``fields`` are its other attributes (``id``, ``seed``, ``metadata``).

        Raises:
            ValueError: no step was recorded.
        """
        if not self._actions:
            raise ValueError("an episode needs at least one step; none was recorded")
        steps = len(self._actions)
        infos = {k: np.asarray(values, dtype=np.float64) for k, values in self._infos.items() if len(values) == steps}
        if self._states is not None:
            infos["state"] = np.stack(self._states)
        return Episode(
            observations=np.stack(self._observations).astype(np.float32),
            actions=np.stack(self._actions),
            rewards=np.asarray(self._rewards, dtype=np.float64),
            terminations=np.asarray(self._terminations, dtype=bool),
            truncations=np.asarray(self._truncations, dtype=bool),
            infos=infos,
            **fields,
        )
