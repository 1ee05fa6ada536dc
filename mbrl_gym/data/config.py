"""What a multi-snapshot collection is: task, agent, budget, snapshots, rollouts, seeds."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from typing import Any

from mbrl_gym.common.config import JsonConfig
from mbrl_gym.data.agents import algorithm_class
from mbrl_gym.data.rollout import CorrelatedNoise
from mbrl_gym.envs.task_spec import get_task_spec, parse_task_name


@dataclass(frozen=True)
class CollectConfig(JsonConfig):
    """A multi-snapshot collection (the paper's dataset: snapshots of a training agent, rolled out).

    Attributes:
        task: the task, e.g. ``"cartpole-swingup"``.
        algo: ``"sac"`` (default), ``"td3"``, ``"ppo"`` or ``"tqc"`` (sb3-contrib).
        total_timesteps: training budget in control steps (the dataset's steps, over all training envs),
            whatever ``action_repeat`` is; rounded down to whole training episodes (off-policy) or PPO
            rollouts, since snapshots fall on those.
        n_snapshots: policies saved during training and rolled out (the last at the end).
        episodes_per_snapshot: rollout episodes recorded per snapshot.
        first_snapshot: timestep of the first snapshot; default 2% of training, so the first snapshot
            acts almost at random.
        snapshot_steps: explicit snapshot timesteps (control steps) instead of evenly spaced ones (then ``n_snapshots``
            must equal their number and ``total_timesteps`` their last).
        seed: seeds training (SB3 and the training envs' initial states) and the rollouts.
        control_dt: the environment's control step in seconds (default dm_control's).
        time_limit_s: episode length in seconds (default dm_control's).
        reward: the reward the agent trains on: ``"dense"`` (the task's batched reward) or ``"task"``
            (dm_control's); None picks dense where the task has one. Both are recorded either way.
        n_envs: training environments stepped together (a DummyVecEnv).
        action_repeat: control steps the agent holds each action for (training and rollouts): it decides
            every ``action_repeat`` control steps and learns from the sum of their rewards, while the
            dataset still records every control step. 1 (default) decides every step.
        hyperparams: keyword arguments for the algorithm (JSON values), over collection's defaults;
            counts in them (``learning_starts``, ``train_freq``, ``n_steps``) are agent decisions.
        deterministic_rollouts: roll the snapshots out with their mean action instead of sampling.
        action_noise_sigma: TD3's Gaussian exploration noise (training and stochastic rollouts), in units
            of half the action range.
        rollout_noise_std: exploration noise added to every rollout decision of any algorithm (training is
            untouched), in units of half the action range; 0 (default) adds none. It replaces TD3's
            ``action_noise_sigma`` in the rollouts. The dataset records the actions taken, noise included.
        rollout_noise_correlation_s: the rollout noise's correlation time in seconds (``CorrelatedNoise``);
            0 draws it afresh every decision.
        return_window: training episodes the recorded mean training return of a snapshot averages.
        test_fraction: share of each snapshot's episodes in the stored test split.
        dataset_id: the Minari id; default ``mbrl_gym/<task>-<algo>-v0``.
        log_transitions: also store every training transition as a second Minari dataset
            (``...-training-v0``).
        device: torch device for the agent.
    """

    task: str
    algo: str = "sac"
    total_timesteps: int = 100_000
    n_snapshots: int = 5
    episodes_per_snapshot: int = 100
    first_snapshot: int | None = None
    snapshot_steps: tuple[int, ...] | None = None
    seed: int = 0
    control_dt: float | None = None
    time_limit_s: float | None = None
    reward: str | None = None
    n_envs: int = 1
    action_repeat: int = 1
    hyperparams: dict[str, Any] = field(default_factory=dict)
    deterministic_rollouts: bool = False
    action_noise_sigma: float = 0.1
    rollout_noise_std: float = 0.0
    rollout_noise_correlation_s: float = 0.0
    return_window: int = 10
    test_fraction: float = 0.2
    dataset_id: str | None = None
    log_transitions: bool = False
    device: str = "cpu"

    def _validate(self) -> None:
        domain, task = parse_task_name(self.task)  # ValueError naming an unknown task
        object.__setattr__(self, "task", f"{domain}-{task}")
        object.__setattr__(self, "algo", self.algo.lower())
        algorithm_class(self.algo)  # ValueError naming an unknown algorithm
        for name in (
            "total_timesteps",
            "n_snapshots",
            "episodes_per_snapshot",
            "n_envs",
            "return_window",
            "action_repeat",
        ):
            value = getattr(self, name)
            if value < 1:
                raise ValueError(f"CollectConfig.{name} must be a positive integer, got {value!r}")
        if self.episodes_per_snapshot < 2:
            raise ValueError(
                f"CollectConfig.episodes_per_snapshot must be >= 2, got {self.episodes_per_snapshot}: the dataset's "
                "train/test split holds out episodes within each snapshot, so models need 2 or more to train"
            )
        if self.first_snapshot is not None and self.first_snapshot < 1:
            raise ValueError(
                f"CollectConfig.first_snapshot must be a positive timestep or None, got {self.first_snapshot}"
            )
        if self.seed < 0:
            raise ValueError(f"CollectConfig.seed must be >= 0, got {self.seed}")
        self._require_positive_seconds("control_dt", "time_limit_s")
        if self.snapshot_steps is not None:
            if len(self.snapshot_steps) != self.n_snapshots:
                raise ValueError(
                    f"snapshot_steps lists {len(self.snapshot_steps)} timesteps but n_snapshots is {self.n_snapshots}"
                )
            if self.snapshot_steps and self.snapshot_steps[-1] != self.total_timesteps:
                raise ValueError(
                    f"the last snapshot ({self.snapshot_steps[-1]}) must be at total_timesteps ({self.total_timesteps})"
                )
        if not 0.0 < self.test_fraction < 1.0:
            raise ValueError(f"CollectConfig.test_fraction must be in (0, 1), got {self.test_fraction}")
        if self.reward not in (None, "dense", "task"):
            raise ValueError(f"CollectConfig.reward must be 'dense', 'task' or None, got {self.reward!r}")
        if self.reward == "dense" and not get_task_spec(self.task).has_batched_reward:
            raise ValueError(f"{self.task} has no dense (batched) reward; use reward='task'")
        for name in ("action_noise_sigma", "rollout_noise_std", "rollout_noise_correlation_s"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ValueError(f"CollectConfig.{name} must be a finite number >= 0, got {value!r}")
        if self.dataset_id is not None and not _is_versioned(self.dataset_id):
            raise ValueError(
                f"dataset_id must end in -v<N> (Minari's rule), e.g. 'mbrl_gym/x-v0'; got {self.dataset_id!r}"
            )
        try:
            json.dumps(self.hyperparams)
        except TypeError as error:
            raise ValueError(f"hyperparams must be JSON values (numbers, strings, lists, dicts): {error}") from None
        if "policy" in self.hyperparams or "env" in self.hyperparams or "seed" in self.hyperparams:
            raise ValueError("hyperparams may not set policy, env or seed (collection sets them)")

    @property
    def resolved_dataset_id(self) -> str:
        return self.dataset_id or f"mbrl_gym/{self.task}-{self.algo}-v0"

    def env_kwargs(self) -> dict[str, Any]:
        """Keyword arguments of ``gym.make`` (stored in the dataset's env spec)."""
        kwargs: dict[str, Any] = {}
        if self.control_dt is not None:
            kwargs["control_timestep"] = float(self.control_dt)
        if self.time_limit_s is not None:
            kwargs["time_limit_s"] = float(self.time_limit_s)
        if self.reward is not None:
            kwargs["reward"] = self.reward
        return kwargs

    def rollout_noise(self) -> CorrelatedNoise:
        """The noise the snapshots' rollouts add to their actions (std 0: none)."""
        if self.rollout_noise_std > 0:
            return CorrelatedNoise(self.rollout_noise_std, self.rollout_noise_correlation_s)
        td3_noise = self.action_noise_sigma if self.algo == "td3" and not self.deterministic_rollouts else 0.0
        return CorrelatedNoise(td3_noise)

    def comparable(self) -> dict[str, Any]:
        """The config as plain JSON values (tuples as lists), for comparing with a saved one."""
        return json.loads(self.to_json())


def _is_versioned(dataset_id: str) -> bool:
    stem, _, version = dataset_id.rpartition("-v")
    return bool(stem) and version.isdigit()
