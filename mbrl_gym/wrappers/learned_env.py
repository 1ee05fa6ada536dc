"""A Gymnasium environment whose dynamics are a learned model: imagination for Dyna / MBPO agents."""

from __future__ import annotations

from typing import Any, Literal

import gymnasium as gym
import numpy as np
import torch

from mbrl_gym.envs.task_spec import get_task_spec
from mbrl_gym.models.checkpoint import load_model
from mbrl_gym.models.ensemble import DynamicsEnsemble


class LearnedModelEnv(gym.Env[np.ndarray, np.ndarray]):
    """Steps a ``DynamicsEnsemble`` instead of the simulator, with the task's reward.

    Args:
        model: the trained ensemble (its ``dt`` is this env's step).
        task: the task whose batched reward and action bounds are used, e.g. ``"cartpole-swingup"``.
        start_observations: ``[N, obs_dim]`` observations an episode may start from (e.g. a
            dataset's), drawn uniformly; or
        real_env: an environment whose ``reset()`` observation starts each episode.
        member: ``"episode"`` draws one ensemble member per episode, ``"step"`` one per step.
        max_episode_steps: steps before truncation (default: the task's episode length at ``dt``).
        sample: draw a stochastic model's noise (deterministic models ignore it).
        device: where the model runs.
    """

    metadata = {"render_modes": []}

    def __init__(
        self,
        model: DynamicsEnsemble,
        task: str,
        start_observations: np.ndarray | None = None,
        real_env: gym.Env | None = None,
        member: Literal["episode", "step"] = "episode",
        max_episode_steps: int | None = None,
        sample: bool = True,
        device: str = "cpu",
    ):
        spec = get_task_spec(task)
        if spec.reward is None:
            raise ValueError(f"{spec.name} has no batched reward for a learned-model env")
        if (model.obs_dim, model.action_dim) != (spec.obs_dim, spec.action_dim):
            raise ValueError(
                f"the model's sizes ({model.obs_dim}, {model.action_dim}) do not match {spec.name}'s "
                f"({spec.obs_dim}, {spec.action_dim})"
            )
        if (start_observations is None) == (real_env is None):
            raise ValueError("give exactly one of start_observations (e.g. a dataset's) and real_env")
        if start_observations is not None:
            start_observations = np.asarray(start_observations, dtype=np.float32)
            if (
                start_observations.ndim != 2
                or start_observations.shape[1] != spec.obs_dim
                or not len(start_observations)
            ):
                raise ValueError(f"start_observations must be [N, {spec.obs_dim}], got {start_observations.shape}")
        if member not in ("episode", "step"):
            raise ValueError(f"member must be 'episode' or 'step', got {member!r}")
        self.model = model.to(device).eval()
        self.spec_task = spec
        self.reward_fn = spec.reward
        self.start_observations = start_observations
        self.real_env = real_env
        self.member_mode = member
        self.sample = sample and model.stochastic
        self.device = torch.device(device)
        self.dt = model.dt
        limit = max_episode_steps
        if limit is not None and (isinstance(limit, bool) or not isinstance(limit, int) or limit < 1):
            raise ValueError(f"max_episode_steps must be a positive integer or None, got {max_episode_steps!r}")
        self.max_episode_steps = spec.episode_steps(model.dt) if max_episode_steps is None else max_episode_steps
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (spec.obs_dim,), np.float32)
        self.action_space: gym.spaces.Box = gym.spaces.Box(spec.action_low, spec.action_high, dtype=np.float32)
        self._obs: np.ndarray | None = None
        self._member = 0
        self._steps = 0
        self._generator = torch.Generator(device=self.device)

    @classmethod
    def from_checkpoint(cls, path: str, task: str | None = None, **kwargs: Any) -> LearnedModelEnv:
        """Load a saved model; ``task`` defaults to the one it was trained for."""
        model, meta = load_model(path, kwargs.get("device", "cpu"))
        return cls(model, task or meta["task"], **kwargs)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        starts, real_env = self.start_observations, self.real_env
        if starts is not None:
            obs = starts[self.np_random.integers(len(starts))]
        elif real_env is not None:
            obs, _ = real_env.reset(seed=None if seed is None else int(self.np_random.integers(2**31)))
        else:  # the constructor takes exactly one of them
            raise RuntimeError("LearnedModelEnv has neither start observations nor a real env")
        self._obs = np.asarray(obs, dtype=np.float32).copy()
        self._member = int(self.np_random.integers(self.model.n_members))
        self._generator.manual_seed(int(self.np_random.integers(2**62)))
        self._steps = 0
        return self._obs.copy(), {"member": self._member}

    def step(self, action: np.ndarray):
        if self._obs is None:
            raise RuntimeError("call reset() before step()")
        action = np.asarray(action, dtype=np.float32).reshape(self.action_space.shape)
        if not np.all(np.isfinite(action)):
            raise ValueError(f"action contains NaN or inf: {action}")
        action = np.clip(action, self.action_space.low, self.action_space.high)
        if self.member_mode == "step":
            self._member = int(self.np_random.integers(self.model.n_members))
        with torch.inference_mode():
            # One member's prediction: run the ensemble on a batch of one per member, keep ours.
            obs = torch.as_tensor(self._obs, device=self.device).expand(self.model.n_members, 1, -1)
            act = torch.as_tensor(action, device=self.device).expand(self.model.n_members, 1, -1)
            nxt = self.model.step(obs, act, sample=self.sample, generator=self._generator)[self._member, 0]
        next_obs = nxt.cpu().numpy().astype(np.float32)
        terminated = not bool(np.all(np.isfinite(next_obs)))  # a diverged prediction ends the episode
        if terminated:
            next_obs = np.nan_to_num(next_obs, nan=0.0, posinf=0.0, neginf=0.0)
        reward = float(self.reward_fn(next_obs.astype(np.float64), action.astype(np.float64)))
        self._obs = next_obs
        self._steps += 1
        truncated = self.max_episode_steps is not None and self._steps >= self.max_episode_steps
        return next_obs.copy(), reward, terminated, bool(truncated and not terminated), {"member": self._member}
