"""A wrapper that learns a dynamics model from whatever agent steps the environment."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from mbrl_gym.models.config import ModelConfig, TrainingConfig
from mbrl_gym.models.data import Trajectories
from mbrl_gym.models.ensemble import DynamicsEnsemble
from mbrl_gym.models.trainer import FitResult, train_model


class ModelLearningWrapper(gym.Wrapper):
    """Records every transition through the environment and (re)trains a dynamics ensemble on them.

    Training runs every ``train_every`` steps (and on demand with ``train_model``) on the
    episodes recorded so far, the unfinished one included; a fifth of the finished episodes is
    held out for validation once there are at least five. The latest model is ``self.model``.

    Args:
        env: an mbrl_gym environment (or any env with a Box observation and action space).
        model_config, training: the model and how each (re)training fits it.
        train_every: environment steps between retrainings; None trains only on demand.
        min_steps: transitions needed before the first training.
        max_episodes: keep at most this many recent episodes (a replay window); None keeps all.
    """

    def __init__(
        self,
        env: gym.Env,
        model_config: ModelConfig,
        training: TrainingConfig,
        train_every: int | None = None,
        min_steps: int = 100,
        max_episodes: int | None = None,
    ):
        super().__init__(env)
        if not isinstance(env.observation_space, gym.spaces.Box) or not isinstance(env.action_space, gym.spaces.Box):
            raise TypeError("ModelLearningWrapper needs Box observation and action spaces")
        self.model_config = model_config
        self.training = training
        self.train_every = train_every
        self.min_steps = min_steps
        self.max_episodes = max_episodes
        self.control_dt = float(getattr(env.unwrapped, "control_dt", model_config.dt))
        self.episodes: list[tuple[list[np.ndarray], list[np.ndarray]]] = []
        self.model: DynamicsEnsemble | None = None
        self.last_fit: FitResult | None = None
        self.total_steps = 0

    def reset(self, **kwargs: Any):
        obs, info = self.env.reset(**kwargs)
        self.episodes.append(([np.asarray(obs, np.float32).copy()], []))
        if self.max_episodes is not None and len(self.episodes) > self.max_episodes:
            self.episodes = self.episodes[-self.max_episodes :]
        return obs, info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        if not self.episodes:
            raise RuntimeError("call reset() before step()")
        observations, actions = self.episodes[-1]
        # The observation returned with terminated/truncated is the true last one of the episode.
        observations.append(np.asarray(obs, np.float32).copy())
        actions.append(np.asarray(action, np.float32).reshape(self.action_space.shape).copy())
        self.total_steps += 1
        if self.train_every and self.total_steps % self.train_every == 0 and self.n_transitions >= self.min_steps:
            self.train_model()
        return obs, reward, terminated, truncated, info

    @property
    def n_transitions(self) -> int:
        return sum(len(a) for _, a in self.episodes)

    def recorded(self) -> Trajectories:
        """The recorded episodes (those with at least one step)."""
        kept = [(np.stack(o), np.stack(a)) for o, a in self.episodes if a]
        if not kept:
            raise ValueError("no transitions recorded yet")
        return Trajectories([o for o, _ in kept], [a for _, a in kept], self.control_dt)

    def train_model(self, progress: bool = False) -> FitResult:
        """Fit a fresh ensemble on everything recorded; returns the fit and sets ``self.model``."""
        data = self.recorded()
        n = len(data.observations)
        if n >= 5:
            test_idx = set(range(n - max(1, n // 5), n))  # the most recent episodes validate
            train = Trajectories(
                [o for i, o in enumerate(data.observations) if i not in test_idx],
                [a for i, a in enumerate(data.actions) if i not in test_idx],
                data.dt,
            )
            test = Trajectories(
                [data.observations[i] for i in sorted(test_idx)], [data.actions[i] for i in sorted(test_idx)], data.dt
            )
        else:
            train = test = data
        self.last_fit = train_model(train, test, self.model_config, self.training, progress=progress)
        self.model = self.last_fit.model
        return self.last_fit
