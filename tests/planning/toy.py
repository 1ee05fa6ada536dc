"""A closed-form dynamics for planner tests: a point on a line, x' = x + dt * u, |u| <= 1."""

import numpy as np
import torch

from mbrl_gym.envs.layout import ObservationLayout
from mbrl_gym.envs.rewards import TaskReward
from mbrl_gym.planning import Dynamics, Rollout


class ReachReward(TaskReward):
    description = "the position itself, clipped to [0, 1]: the optimum runs right at full speed"

    def compute(self, next_obs, action):
        return next_obs[..., 0]


class PointDynamics(Dynamics):
    def __init__(self, dt=0.05, n_members=1):
        self.dt = dt
        self.obs_dim, self.action_dim, self.n_members = 1, 1, n_members
        self.action_low, self.action_high = np.array([-1.0], np.float32), np.array([1.0], np.float32)
        self.reward = ReachReward(ObservationLayout({"x": 1}), 1)
        self.calls = 0

    def start_state(self, observation):
        return torch.as_tensor(observation, dtype=torch.float32)

    def rollout(self, start, actions):
        self.calls += 1
        x = start[0] + self.dt * torch.cumsum(actions[..., 0], dim=1)  # [B, T]
        obs = x[None, ..., None].expand(self.n_members, -1, -1, -1)
        rewards = self.reward(obs, actions[None].expand(self.n_members, -1, -1, -1))
        return Rollout(obs, rewards, torch.ones(len(x), dtype=bool))


def optimal_return(dt=0.05, steps=20):
    """u = 1 throughout: x_t = dt * t, so the return is dt * (1 + ... + steps)."""
    return dt * steps * (steps + 1) / 2


class SplitOpinionDynamics(PointDynamics):
    """Two members that agree on moving left and disagree on moving right: member 1 moves three
    times as far to the right as member 0 does, so right is good on average but uncertain."""

    def __init__(self, dt=0.05):
        super().__init__(dt, n_members=2)

    def rollout(self, start, actions):
        u = actions[..., 0]
        right = torch.stack([u, torch.where(u > 0, 3 * u, u)])  # [E, B, T]
        x = start[0] + self.dt * torch.cumsum(right, dim=2)
        obs = x[..., None]
        rewards = self.reward(obs, actions[None].expand(self.n_members, -1, -1, -1))
        return Rollout(obs, rewards, torch.ones(u.shape[0], dtype=bool))
