"""A learned dynamics ensemble behind the planner's Dynamics interface."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from mbrl_gym.common.device import resolve_device
from mbrl_gym.envs.rewards import TaskReward
from mbrl_gym.envs.task_spec import get_task_spec, task_reward
from mbrl_gym.models.checkpoint import load_model
from mbrl_gym.models.ensemble import DynamicsEnsemble
from mbrl_gym.planning.config import Precision
from mbrl_gym.planning.dynamics import Dynamics, Rollout

_DTYPES: dict[str, torch.dtype] = {"fp32": torch.float32, "bf16": torch.bfloat16}


class LearnedDynamics(Dynamics):
    """Plans through a ``DynamicsEnsemble``, as the paper does.

    Every action sequence is rolled out under every member (``Rollout`` ``[E, B, ...]``): each
    particle keeps one member for its whole rollout, and the planner scores a sequence by its
    reward averaged over members. Stochastic models draw their noise at every step. All on
    tensors under ``torch.inference_mode``, one batched forward per model step.

    Args:
        model: the trained ensemble.
        reward: the task's batched reward, evaluated on predicted observations.
        action_low, action_high: action bounds ``[A]``.
        action_substeps: environment control steps per model step (the model was trained on the
            mean action over them; the planner averages its plan over them likewise).
        device: where to run; default the model's.
        sample: draw the stochastic model's noise (default True; ignored for deterministic models).
        seed: seeds that noise.
        task: the task's name, for records (``from_checkpoint`` sets it).
        precision: dtype of the network in rollouts, ``"fp32"`` or ``"bf16"`` (weights cast once
            per rollout; predictions, rewards and everything the planner computes stay float32).
            A planner's ``PlannerConfig.precision`` must match it.
    """

    def __init__(
        self,
        model: DynamicsEnsemble,
        reward: TaskReward,
        action_low: np.ndarray,
        action_high: np.ndarray,
        action_substeps: int = 1,
        device: str | torch.device | None = None,
        sample: bool = True,
        seed: int = 0,
        task: str | None = None,
        precision: Precision = "fp32",
    ):
        if precision not in _DTYPES:
            raise ValueError(f"precision must be one of {sorted(_DTYPES)}, got {precision!r}")
        if reward is None:
            raise ValueError("reward is None: the task has no batched reward, so it cannot be planned with")
        if reward.obs_dim != model.obs_dim or reward.action_dim != model.action_dim:
            raise ValueError(
                f"the model predicts {model.obs_dim} observations from {model.action_dim} actions, but the task's "
                f"reward expects {reward.obs_dim} and {reward.action_dim}"
            )
        self.device = torch.device(device) if device is not None else next(model.parameters()).device
        self.model = model.to(self.device).eval()
        self.reward = reward
        self.dt = model.dt
        self.obs_dim, self.action_dim, self.n_members = model.obs_dim, model.action_dim, model.n_members
        self.action_low = np.asarray(action_low, dtype=np.float32)
        self.action_high = np.asarray(action_high, dtype=np.float32)
        self.action_substeps = int(action_substeps)
        self.sample = sample and model.stochastic
        self.generator = torch.Generator(device=self.device).manual_seed(seed)
        self.task = task
        self.precision = precision

    def seed(self, seed: int) -> None:
        self.generator.manual_seed(seed)

    @classmethod
    def from_checkpoint(
        cls,
        path: str | Path,
        task: str | None = None,
        device: str | None = None,
        project_unit_pairs: bool = False,
        reward_options: dict[str, float] | None = None,
        **kwargs,
    ) -> LearnedDynamics:
        """Load a trained model (``model.pt`` or its folder) with its task's reward and bounds.

        ``task`` defaults to the one the model was trained for; a different task is allowed
        (transfer between walker tasks) if its observation and action sizes match and it has a
        batched reward (``ValueError`` otherwise). ``project_unit_pairs`` keeps the model's predictions of
        the task's (cosine, sine) pairs on the unit circle (``ModelConfig.unit_pairs``), also for a model
        trained without it. ``reward_options`` builds the task's reward with those keyword options
        (``PlannerConfig.reward_options``, ``envs.task_spec.task_reward``).
        """
        resolved = resolve_device("cpu" if device is None else device)
        model, meta = load_model(path, resolved)
        trained_on = meta.get("task")
        name = task if task is not None else trained_on
        if name is None:
            raise ValueError(f"the model at {path} does not say which task it was trained for; give the task")
        spec = get_task_spec(name)
        if spec.reward is None:
            raise ValueError(
                f"{spec.name} has no batched reward, so it cannot be planned with; "
                "`mbrl-gym envs` lists each task's batched_reward"
            )
        if (spec.obs_dim, spec.action_dim) != (model.obs_dim, model.action_dim):
            raise ValueError(
                f"the model at {path} was trained on {trained_on or 'another task'} (observation size {model.obs_dim}, "
                f"action size {model.action_dim}); {spec.name} has observation size {spec.obs_dim} and action size "
                f"{spec.action_dim}, so the model cannot plan there; train one on {spec.name}'s data"
            )
        if project_unit_pairs:
            model = model.with_config(unit_pairs=spec.require_unit_pairs("project_unit_pairs"))
        return cls(
            model,
            task_reward(spec.name, reward_options),
            spec.action_low,
            spec.action_high,
            action_substeps=int(meta.get("action_substeps", 1)),
            device=resolved,
            task=spec.name,
            **kwargs,
        )

    def start_state(self, observation: np.ndarray) -> torch.Tensor:
        obs = torch.as_tensor(np.asarray(observation, dtype=np.float32), device=self.device)
        if obs.shape != (self.obs_dim,):
            raise ValueError(f"the model takes observations of shape ({self.obs_dim},), got {tuple(obs.shape)}")
        return obs

    def rollout(self, start: torch.Tensor, actions: torch.Tensor) -> Rollout:
        if actions.dim() != 3 or actions.shape[2] != self.action_dim:
            raise ValueError(f"actions must be [B, T, {self.action_dim}], got {tuple(actions.shape)}")
        with torch.inference_mode():
            actions = actions.to(self.device, torch.float32)
            n_seq = actions.shape[0]
            obs0 = start.to(self.device, torch.float32).expand(n_seq, self.obs_dim)
            predictions = self.model.rollout(
                obs0, actions, sample=self.sample, generator=self.generator, compute_dtype=_DTYPES[self.precision]
            )
            finite = torch.isfinite(predictions)
            valid = finite.all(dim=3).all(dim=2).all(dim=0)
            if not bool(valid.all()):
                predictions = torch.where(finite, predictions, torch.zeros_like(predictions))
            member_actions = actions.expand(self.n_members, *actions.shape)
            # The reward is written for NumPy and torch alike; on tensors it returns the tensor itself.
            rewards = torch.as_tensor(self.reward(predictions, member_actions))
        return Rollout(predictions, rewards, valid)
