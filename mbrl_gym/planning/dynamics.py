"""The planner's only view of the world: batched rollouts of action sequences.

The simulator (``SimulatorDynamics``) and learned models both
implement ``Dynamics``; the planner never asks which one it holds.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from mbrl_gym.envs.rewards import TaskReward


@dataclass
class Rollout:
    """Predictions for B action sequences of T steps under E ensemble members (E = 1 for the simulator).

    Attributes:
        observations: ``[E, B, T, obs_dim]``, the observation after each step.
        rewards: ``[E, B, T]``, the task's reward of each step, r_t = f(x_{t+1}, u_t).
        valid: ``[B]`` bool, False where a rollout diverged (simulator instability, NaN) under any
            member; the planner discards those sequences.
    """

    observations: torch.Tensor
    rewards: torch.Tensor
    valid: torch.Tensor


class Dynamics(abc.ABC):
    """A model of a task's dynamics that rolls out batches of action sequences.

    Attributes:
        dt: seconds per predicted step; plans are interpolated at this step.
        obs_dim, action_dim: sizes of observations and actions.
        n_members: ensemble members E in every ``Rollout``.
        action_low, action_high: action bounds, ``[action_dim]`` float32.
        reward: the task's batched reward on (next observation, action).
        action_substeps: environment control steps per dynamics step whose actions the dynamics
            take as one (their mean); the planner averages its plan over them. 1 for the simulator,
            which holds each action for its whole step.
        bound_to_env: True where rollouts start from one environment's live simulator (which then
            needs dynamics of its own per environment); False where they start from the given
            observation, so one instance serves any number of environments (a learned model).
    """

    dt: float
    action_substeps: int = 1
    bound_to_env: bool = False
    obs_dim: int
    action_dim: int
    n_members: int = 1
    action_low: np.ndarray
    action_high: np.ndarray
    reward: TaskReward

    @abc.abstractmethod
    def start_state(self, observation: np.ndarray) -> Any:
        """The start of a rollout from the current ``observation`` [obs_dim] of the real environment.

        A learned model starts from the observation itself; the simulator reads its bound
        environment's physics state (and checks that it produces this observation).
        """

    @abc.abstractmethod
    def rollout(self, start: Any, actions: torch.Tensor) -> Rollout:
        """Predict ``actions`` [B, T, action_dim] (in bounds, at ``dt`` seconds per step) from ``start``."""

    def reset(self) -> None:  # noqa: B027  (optional hook, a no-op by default)
        """Called at the start of every episode (the simulator re-reads per-episode model constants)."""

    def seed(self, seed: int) -> None:  # noqa: B027  (optional hook, a no-op by default)
        """Restart the dynamics' own randomness from ``seed`` (a stochastic model's sampling); dynamics
        without any, like the simulator and deterministic models, ignore it."""

    def __repr__(self) -> str:
        return f"{type(self).__name__}(dt={self.dt:g} s, obs_dim={self.obs_dim}, action_dim={self.action_dim})"
