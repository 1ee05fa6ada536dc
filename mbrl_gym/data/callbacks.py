"""Stable-Baselines3 callbacks: policy snapshots during training, a log of every transition, a progress bar.

All three work with any SB3 algorithm (off-policy: SAC, TD3, TQC, ...; on-policy: PPO, A2C) and
vectorised training environments.
"""

from __future__ import annotations

import io
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.on_policy_algorithm import OnPolicyAlgorithm

from mbrl_gym.common.io import atomic_write_bytes, atomic_write_json
from mbrl_gym.data.episode import Episode
from mbrl_gym.data.schedule import SnapshotInfo, check_snapshot_steps, snapshot_schedule


def save_model_atomic(model: BaseAlgorithm, path: str | Path) -> Path:
    """``model.save`` to ``path`` (a ``.zip``) through a temporary file, so a crash never leaves half a zip."""
    buffer = io.BytesIO()
    model.save(buffer)
    path = Path(path)
    atomic_write_bytes(path, buffer.getvalue())
    return path


def training_return(model: BaseAlgorithm, window: int) -> tuple[float, float, int]:
    """``(mean return, mean normalised score, episodes)`` of the last ``window`` finished training episodes."""
    infos = list(model.ep_info_buffer or [])[-window:]
    if not infos:
        return float("nan"), float("nan"), 0
    returns = np.array([float(i["r"]) for i in infos])
    lengths = np.array([float(i["l"]) for i in infos])
    return float(returns.mean()), float((returns * 1000.0 / lengths).mean()), len(infos)


def snapshot_granularity(model: BaseAlgorithm) -> int:
    """Timesteps between the points where a snapshot can be taken: one PPO rollout, else one env step."""
    n_envs = model.n_envs
    if isinstance(model, OnPolicyAlgorithm):
        return model.n_steps * n_envs
    return n_envs


class SnapshotCallback(BaseCallback):
    """Saves the policy at chosen timesteps during ``learn``: ``save_dir/snapshot_<i>.zip`` + ``snapshots.json``.

    Give either ``timesteps`` (explicit) or ``n_snapshots`` (evenly spaced over this ``learn`` call,
    the first early so the snapshots span near-random to trained behaviour). A snapshot is taken at
    the first point at or after its timestep where the policy has been updated on all data so far
    (before the next rollout, or at the end of training), so the snapshot at the final timestep
    equals the trained model. Each records its timestep and the mean training return at that point.

    Args:
        save_dir: folder for the zips and the ``snapshots.json`` index.
        timesteps: timesteps (environment steps over all envs) to save at.
        n_snapshots: number of evenly spaced snapshots (the last at the end of training).
        first_timestep: timestep of the first evenly spaced snapshot (default 2% of training).
        return_window: how many recent training episodes the recorded mean return averages.
        verbose: 1 prints a line per snapshot.
    """

    def __init__(
        self,
        save_dir: str | Path,
        timesteps: Sequence[int] | None = None,
        n_snapshots: int | None = None,
        first_timestep: int | None = None,
        return_window: int = 10,
        verbose: int = 0,
    ):
        super().__init__(verbose)
        if (timesteps is None) == (n_snapshots is None):
            raise ValueError("give exactly one of timesteps (explicit) or n_snapshots (evenly spaced)")
        if return_window < 1:
            raise ValueError(f"return_window must be at least 1 episode, got {return_window}")
        self.save_dir = Path(save_dir)
        self.requested = None if timesteps is None else [int(t) for t in timesteps]
        self.n_snapshots = n_snapshots
        self.first_timestep = first_timestep
        self.return_window = return_window
        self.targets: list[int] = []
        self.snapshots: list[SnapshotInfo] = []

    def _on_training_start(self) -> None:
        start = self.model.num_timesteps
        total = self.locals["total_timesteps"]
        if self.requested is not None:
            self.targets = check_snapshot_steps(self.requested, start=start)
            if self.targets[-1] > total:
                raise ValueError(f"snapshot at timestep {self.targets[-1]} is after the end of training ({total})")
        else:
            assert self.n_snapshots is not None  # __init__ takes exactly one of timesteps and n_snapshots
            self.targets = snapshot_schedule(
                total, self.n_snapshots, self.first_timestep, granularity=snapshot_granularity(self.model), start=start
            )
        self.save_dir.mkdir(parents=True, exist_ok=True)

    def _on_rollout_start(self) -> None:
        self._maybe_snapshot()

    def _on_step(self) -> bool:
        return True

    def _on_training_end(self) -> None:
        self._maybe_snapshot()

    def _maybe_snapshot(self) -> None:
        # A long rollout can pass several targets at once; each gets its own zip of the same policy.
        while len(self.snapshots) < len(self.targets) and self.num_timesteps >= self.targets[len(self.snapshots)]:
            index = len(self.snapshots)
            path = save_model_atomic(self.model, self.save_dir / f"snapshot_{index}.zip")
            mean_return, mean_score, n = training_return(self.model, self.return_window)
            info = SnapshotInfo(index, int(self.num_timesteps), mean_return, mean_score, n, path.name)
            self.snapshots.append(info)
            atomic_write_json(self.save_dir / "snapshots.json", [s.to_dict() for s in self.snapshots])
            if self.verbose:
                print(f"snapshot {index} at timestep {info.timestep}: mean training return {mean_return:.1f}")


class TransitionLogger(BaseCallback):
    """Records every transition the agent experiences during ``learn``, per environment and episode.

    Per step and env: the observation before the step (as the agent saw it), the action sent to the
    environment (clipped/unscaled to its bounds), the reward, the next observation (the true terminal
    observation at episode ends, not the automatic reset's), terminated/truncated, and the values of
    ``info_keys`` found in the step's info. Simulator states are recorded where the environments carry
    ``info["state"]`` (wrap them in ``RecordSimState``).

    Observations and rewards are what the VecEnv returns: normalised if it is a ``VecNormalize``, and
    rewards rounded to float32 by SB3's VecEnvs (the info entries keep the env's float64 values).

    Where the envs hold actions for several steps (``ActionRepeat`` with ``record_steps``), each control
    step is a transition of its own (the held action, its own reward and observation), as in rollouts.

    Args:
        info_keys: per-step info entries to keep (missing ones are skipped).
        chunk_steps: vectorised steps gathered into one block of arrays at a time (memory, not results).
        verbose: SB3's verbosity.
    """

    def __init__(
        self, info_keys: Sequence[str] = ("task_reward", "dense_reward"), chunk_steps: int = 4096, verbose: int = 0
    ):
        super().__init__(verbose)
        self.info_keys = tuple(info_keys)
        self.chunk_steps = int(chunk_steps)
        self._steps: list[dict[str, Any]] = []
        self._chunks: list[dict[str, np.ndarray]] = []
        self._episode = np.zeros(0, dtype=np.int64)  # per env: index of its current episode (none before learn)
        self._next_episode = 0
        self._prev_state: list[np.ndarray | None] = []

    # -- SB3 hooks ------------------------------------------------------------------------------------

    def _on_training_start(self) -> None:
        n_envs = self.training_env.num_envs
        if len(self._episode) == 0:
            self._episode = np.full(n_envs, -1, dtype=np.int64)
            self._prev_state = [None] * n_envs
        starts = np.asarray(self.model._last_episode_starts, dtype=bool)
        for i in range(n_envs):
            # learn() resets the envs unless it continues a previous call; only a reset starts an episode.
            if starts[i] or self._episode[i] < 0:
                self._start_episode(i, self.training_env.reset_infos[i])

    def _on_step(self) -> bool:
        obs = self.model._last_obs
        actions = self.locals.get("clipped_actions", self.locals["actions"])
        rewards, dones, infos = self.locals["rewards"], self.locals["dones"], self.locals["infos"]
        next_obs = np.array(self.locals["new_obs"], copy=True)
        truncated = np.zeros(len(dones), dtype=bool)
        states, next_states = [], []
        for i, done in enumerate(dones):
            if done:
                next_obs[i] = infos[i]["terminal_observation"]
                truncated[i] = bool(infos[i].get("TimeLimit.truncated", False))
            states.append(self._prev_state[i])
            next_states.append(infos[i].get("state"))
        step = {
            "observations": np.array(obs, copy=True),
            "actions": np.array(actions, copy=True),
            "rewards": np.asarray(rewards, dtype=np.float64).copy(),
            "next_observations": next_obs,
            "terminations": np.asarray(dones, dtype=bool) & ~truncated,
            "truncations": truncated,
            "episode": self._episode.copy(),
            "timestep": self.num_timesteps,
        }
        known = [s for s in states if s is not None], [s for s in next_states if s is not None]
        if len(known[0]) == len(known[1]) == len(dones):
            step["states"] = np.stack(known[0])
            step["next_states"] = np.stack(known[1])
        for key in self.info_keys:
            if all(key in info for info in infos):
                step[key] = np.asarray([info[key] for info in infos], dtype=np.float64)
        if "inner_steps" in infos[0]:
            self._steps.extend(_split_inner_steps(step, infos, self.info_keys))
        else:
            self._steps.append(step)
        if len(self._steps) >= self.chunk_steps:
            self._compact()
        for i, done in enumerate(dones):
            if done:
                self._start_episode(i, self.training_env.reset_infos[i])
            else:
                self._prev_state[i] = next_states[i]
        return True

    def _start_episode(self, env_index: int, reset_info: dict[str, Any]) -> None:
        self._episode[env_index] = self._next_episode
        self._next_episode += 1
        self._prev_state[env_index] = reset_info.get("state") if reset_info else None

    # -- results --------------------------------------------------------------------------------------

    def __len__(self) -> int:
        """Transitions recorded (over all envs)."""
        return sum(len(s["rewards"]) for s in self._steps) + sum(len(c["rewards"]) for c in self._chunks)

    def transitions(self) -> dict[str, np.ndarray]:
        """All transitions, step-major then env: arrays with a leading axis of ``len(self)``.

        Keys: ``observations``, ``actions``, ``rewards``, ``next_observations``, ``terminations``,
        ``truncations``, ``episode`` (a run-wide episode index), ``env`` (which env), ``timestep`` (the
        model's timestep counter after the step), ``states``/``next_states`` where recorded, and the
        ``info_keys`` found.
        """
        self._compact()
        if not self._chunks:
            return {}
        keys = [k for k in self._chunks[0] if all(k in c for c in self._chunks)]
        return {k: np.concatenate([c[k] for c in self._chunks]) for k in keys}

    def _compact(self) -> None:
        # Per-step dicts of small arrays cost ~2 KB a step in Python objects; chunks cost the raw bytes.
        if not self._steps:
            return
        n_envs = len(self._steps[0]["rewards"])
        keys = [k for k in self._steps[0] if k != "timestep" and all(k in s for s in self._steps)]
        chunk = {k: np.concatenate([s[k] for s in self._steps]) for k in keys}
        chunk["env"] = np.tile(np.arange(n_envs), len(self._steps))
        chunk["timestep"] = np.repeat([s["timestep"] for s in self._steps], n_envs)
        self._chunks.append(chunk)
        self._steps.clear()

    def episodes(self, include_unfinished: bool = False) -> list[Episode]:
        """The recorded transitions as episodes, in the order they started (see ``episodes_from_transitions``)."""
        return episodes_from_transitions(self.transitions(), include_unfinished)

    def save_npz(self, path: str | Path) -> None:
        """Write ``transitions`` to an ``.npz`` (atomically)."""
        buffer = io.BytesIO()
        arrays: dict[str, Any] = self.transitions()
        np.savez(buffer, **arrays)
        atomic_write_bytes(path, buffer.getvalue())

    def clear(self) -> None:
        """Forget the recorded steps (episodes in progress keep their indices)."""
        self._steps.clear()
        self._chunks.clear()


class TqdmProgress(BaseCallback):
    """A tqdm bar over the whole training run, continuing across several ``learn`` calls.

    Args:
        total_timesteps: the run's last timestep (the bar's total).
        description: the bar's label.
    """

    def __init__(self, total_timesteps: int, description: str = "training"):
        super().__init__(0)
        self.total_timesteps = int(total_timesteps)
        self.description = description
        self._bar = None

    def _on_training_start(self) -> None:
        from tqdm.auto import tqdm

        self._bar = tqdm(
            total=self.total_timesteps,
            initial=self.model.num_timesteps,
            desc=self.description,
            unit="step",
            mininterval=1.0,
            dynamic_ncols=True,
        )

    def _on_step(self) -> bool:
        if self._bar is not None:
            self._bar.update(self.training_env.num_envs)
        return True

    def _on_training_end(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None


def episodes_from_transitions(data: dict[str, np.ndarray], include_unfinished: bool = False) -> list[Episode]:
    """Regroup ``TransitionLogger.transitions`` output into episodes, in the order they started.

    Args:
        data: the transitions (with ``episode`` and ``env`` columns).
        include_unfinished: also return episodes still running when recording stopped (they end neither
            terminated nor truncated).
    """
    if not data:
        return []
    done = data["terminations"] | data["truncations"]
    core = {"observations", "actions", "rewards", "next_observations", "terminations", "truncations"}
    core |= {"episode", "env", "timestep", "states", "next_states"}
    extra = [k for k in data if k not in core]
    result = []
    for episode_id in np.unique(data["episode"]):
        rows = np.flatnonzero(data["episode"] == episode_id)
        if not (done[rows[-1]] or include_unfinished):
            continue
        infos = {k: data[k][rows] for k in extra}
        if "states" in data:
            infos["state"] = np.concatenate([data["states"][rows], data["next_states"][rows[-1:]]])
        result.append(
            Episode(
                observations=np.concatenate([data["observations"][rows], data["next_observations"][rows[-1:]]]),
                actions=data["actions"][rows],
                rewards=data["rewards"][rows],
                terminations=data["terminations"][rows],
                truncations=data["truncations"][rows],
                infos=infos,
                metadata={"env": int(data["env"][rows[0]]), "first_timestep": int(data["timestep"][rows[0]])},
            )
        )
    return result


def _split_inner_steps(
    step: dict[str, Any], infos: Sequence[dict[str, Any]], info_keys: Sequence[str]
) -> list[dict[str, Any]]:
    """One vectorised agent step of held actions as its control steps (``ActionRepeat``'s ``inner_steps``)."""
    inner = [info["inner_steps"] for info in infos]
    counts = {len(s["rewards"]) for s in inner}
    if len(counts) != 1:
        raise RuntimeError(f"training envs held an action for different numbers of steps {sorted(counts)}")
    m = counts.pop()
    steps = []
    for j in range(m):
        last = j == m - 1
        sub = {
            "observations": step["observations"] if j == 0 else np.stack([s["observations"][j - 1] for s in inner]),
            "actions": step["actions"],
            # Rounded as SB3's VecEnv rounds the agent's reward, so every logged reward is alike.
            "rewards": np.asarray([s["rewards"][j] for s in inner], dtype=np.float32).astype(np.float64),
            "next_observations": step["next_observations"] if last else np.stack([s["observations"][j] for s in inner]),
            "terminations": step["terminations"] if last else np.zeros_like(step["terminations"]),
            "truncations": step["truncations"] if last else np.zeros_like(step["truncations"]),
            "episode": step["episode"],
            "timestep": step["timestep"],
        }
        if "states" in step:
            sub["states"] = step["states"] if j == 0 else np.stack([s["infos"][j - 1]["state"] for s in inner])
            sub["next_states"] = np.stack([s["infos"][j]["state"] for s in inner])
        for key in info_keys:
            if all(key in s["infos"][j] for s in inner):
                sub[key] = np.asarray([s["infos"][j][key] for s in inner], dtype=np.float64)
        steps.append(sub)
    return steps
