"""Gymnasium wrappers that collection puts around training environments."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np


def derive_seed(*entropy: int) -> int:
    """A 32-bit seed from integers (``SeedSequence``): independent streams for (run seed, purpose, ...)."""
    return int(np.random.SeedSequence([int(e) for e in entropy]).generate_state(1)[0])


class EpisodeSeeds(gym.Wrapper):
    """Reseeds every reset from ``(seed, stream, episode index)``, ignoring the seed it is given.

    A training run's initial states then depend only on how many episodes each environment has
    started, a number a checkpoint can store and restore: a resumed run sees the same initial states
    as an uninterrupted one.

    Args:
        env: the environment.
        seed: the run's seed.
        stream: which environment of a vectorised set this is (0, 1, ...).
        episode: index of the next episode (nonzero when restoring a checkpoint).
    """

    def __init__(self, env: gym.Env, seed: int, stream: int = 0, episode: int = 0):
        super().__init__(env)
        self.seed_base = int(seed)
        self.stream = int(stream)
        self.next_episode = int(episode)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        del seed  # SB3's VecEnv passes its own seeds on the first reset; ours take precedence
        episode_seed = derive_seed(self.seed_base, 0, self.stream, self.next_episode)
        self.next_episode += 1
        return self.env.reset(seed=episode_seed, options=options)


class RecordSimState(gym.Wrapper):
    """Adds ``info["state"]``, the simulator state after ``reset`` and after each ``step``.

    The state is ``env.unwrapped.get_state()`` (for ``DMCEnv``: the full MuJoCo
    physics state and the solver warm start, float64). It rides in ``info``, so it survives SB3's
    automatic resets: the terminal step's info still holds the terminal state.
    """

    def __init__(self, env: gym.Env):
        super().__init__(env)
        get_state = getattr(env.unwrapped, "get_state", None)
        if not callable(get_state):
            raise TypeError(f"{env.unwrapped!r} has no get_state(); RecordSimState needs a simulator state")
        self._get_state: Callable[[], np.ndarray] = get_state

    def reset(self, **kwargs: Any):
        obs, info = self.env.reset(**kwargs)
        return obs, {**info, "state": self._get_state()}

    def step(self, action: Any):
        obs, reward, terminated, truncated, info = self.env.step(action)
        return obs, reward, terminated, truncated, {**info, "state": self._get_state()}


class ActionRepeat(gym.Wrapper):
    """Holds each action for ``repeat`` steps of the wrapped env; the agent sees one step per decision.

    The returned observation, flags and info are the last inner step's, the reward is the sum of the
    inner rewards (the usual choice: the return of an episode is unchanged). An episode that ends within
    a repeat (a time limit of ``T`` steps that ``repeat`` does not divide) ends the repeat there: the
    last decision of such an episode holds its action for ``T % repeat`` steps.

    Args:
        env: the environment (its steps are the dataset's control steps).
        repeat: control steps per decision (1 changes nothing).
        record_steps: also put every inner step in ``info["inner_steps"]`` (``observations`` [m, O],
            ``rewards`` [m], and ``infos``: each inner step's info), for a log of every control step.
    """

    def __init__(self, env: gym.Env, repeat: int, record_steps: bool = False):
        super().__init__(env)
        if int(repeat) < 1:
            raise ValueError(f"ActionRepeat.repeat must be a positive number of steps, got {repeat!r}")
        self.repeat = int(repeat)
        self.record_steps = bool(record_steps)

    def step(self, action: Any):
        total = 0.0
        observations: list[Any] = []
        rewards: list[float] = []
        infos: list[dict[str, Any]] = []
        for _ in range(self.repeat):
            obs, reward, terminated, truncated, info = self.env.step(action)
            total += float(reward)
            if self.record_steps:
                observations.append(obs)
                rewards.append(float(reward))
                infos.append(info)
            if terminated or truncated:
                break
        if self.record_steps:
            info = {**info, "inner_steps": {"observations": np.stack(observations), "rewards": rewards, "infos": infos}}
        return obs, total, terminated, truncated, info
