"""Record one episode of a policy with everything a model learner needs, simulator states included."""

from __future__ import annotations

import time
from typing import Any, Protocol

import gymnasium as gym
import numpy as np

from mbrl_gym.data.episode import Episode, EpisodeRecorder


class Predictor(Protocol):
    """What SB3 algorithms and policies (and mbrl_gym's MPCPolicy) offer."""

    def predict(
        self, observation: np.ndarray, state: Any = None, episode_start: Any = None, deterministic: bool = False
    ): ...


def record_episode(
    policy: Predictor,
    env: gym.Env,
    seed: int,
    *,
    deterministic: bool = False,
    action_seed: int | None = None,
    action_noise: float = 0.0,
    action_repeat: int = 1,
) -> Episode:
    """Run one episode of ``policy`` from ``env.reset(seed=seed)`` and record it.

    Args:
        policy: anything with SB3's ``predict``.
        env: the environment; where its unwrapped env has ``get_state`` (mbrl_gym's DMCEnv) the simulator
            state at every observation is recorded as ``infos["state"]``.
        seed: the reset seed (it draws the initial state).
        deterministic: the policy's mean action instead of a sample.
        action_seed: seeds torch's global generator (SB3 samples actions from it) and the action noise,
            so the episode is reproducible on its own, whatever ran before it.
        action_noise: Gaussian noise added to each action, in units of half the action range (for
            agents such as TD3 whose policy is deterministic); the sum is clipped to the bounds.
        action_repeat: the policy decides every ``action_repeat`` steps and its action (noise included) is
            held in between; every step is recorded, each with its own observation, reward and state.

    Returns:
        The ``Episode``; ``infos`` also holds every per-step float entry of the env's info
        (``task_reward``, ``dense_reward``), ``metadata`` the final ``score``/``task_score``/``dense_score``
        where the env reports them, and ``wall_s``.
    """
    if action_repeat < 1:
        raise ValueError(f"action_repeat must be a positive number of steps, got {action_repeat!r}")
    get_state = getattr(env.unwrapped, "get_state", None)
    rng = np.random.default_rng(action_seed)
    if action_seed is not None:
        _seed_torch(action_seed)
    low, high = _action_bounds(env)
    started = time.perf_counter()
    obs, _ = env.reset(seed=seed)
    recorder = EpisodeRecorder(obs, state=get_state() if get_state is not None else None)
    episode_start = np.ones(1, dtype=bool)
    info: dict[str, Any] = {}
    done = False
    while not done:
        if len(recorder) % action_repeat == 0:
            action, _ = policy.predict(obs, episode_start=episode_start, deterministic=deterministic)
            episode_start[:] = False
            action = np.asarray(action, dtype=np.float32).reshape(env.action_space.shape)
            if action_noise > 0:
                action = _add_noise(action, rng, action_noise, low, high)
        obs, reward, terminated, truncated, info = env.step(action)
        state = get_state() if get_state is not None else None
        recorder.step(action, float(reward), obs, terminated, truncated, info, state)
        done = terminated or truncated
    metadata: dict[str, Any] = {k: float(info[k]) for k in ("score", "task_score", "dense_score") if k in info}
    metadata["wall_s"] = time.perf_counter() - started
    return recorder.episode(seed=int(seed), metadata=metadata)


def _seed_torch(seed: int) -> None:
    import torch  # on first use: importing this module stays light

    torch.manual_seed(seed)


def _add_noise(action: np.ndarray, rng: np.random.Generator, sigma: float, low: np.ndarray, high: np.ndarray):
    """``action`` plus Gaussian noise of ``sigma`` half action ranges, clipped to the bounds."""
    noise = rng.normal(0.0, sigma, size=action.shape) * (high - low) / 2
    return np.clip(action + noise, low, high).astype(np.float32)


def _action_bounds(env: gym.Env) -> tuple[np.ndarray, np.ndarray]:
    space = env.action_space
    if not isinstance(space, gym.spaces.Box):
        raise TypeError(f"record_episode needs a Box action space (for its bounds), got {type(space).__name__}")
    return space.low, space.high
