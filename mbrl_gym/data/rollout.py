"""Record one episode of a policy with everything a model learner needs, simulator states included."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any, Protocol

import gymnasium as gym
import numpy as np

from mbrl_gym.data.episode import Episode, EpisodeRecorder


class Predictor(Protocol):
    """What SB3 algorithms and policies (and mbrl_gym's MPCPolicy) offer."""

    def predict(
        self, observation: np.ndarray, state: Any = None, episode_start: Any = None, deterministic: bool = False
    ): ...


@dataclass(frozen=True)
class CorrelatedNoise:
    """Exploration noise that persists: a stationary Gaussian AR(1) (Ornstein-Uhlenbeck) process per action entry.

    Added to a snapshot's actions, it widens the actions a dataset holds around the agent's, with strokes that
    last about ``correlation_s`` as a planner's candidates do (whether a model then plans better is the task's
    to say: on walker-walk it did not, docs/results.md). Each decision's noise is
    ``a * previous + sqrt(1 - a**2) * std * N(0, 1)`` with ``a = exp(-decision_dt / correlation_s)``, the first
    drawn from the stationary law, so every decision's noise has standard deviation ``std`` and two decisions
    ``d`` seconds apart correlate by ``exp(-d / correlation_s)``.

    Attributes:
        std: the noise's standard deviation, in units of half the action range.
        correlation_s: its correlation time in seconds; 0 draws every decision's noise afresh (white).
    """

    std: float
    correlation_s: float = 0.0

    def __post_init__(self) -> None:
        for name in ("std", "correlation_s"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ValueError(f"CorrelatedNoise.{name} must be a finite number >= 0, got {value!r}")

    def carry(self, decision_dt: float) -> float:
        """The share ``a`` of one decision's noise that the next keeps, ``decision_dt`` seconds later."""
        if decision_dt <= 0:
            raise ValueError(f"decision_dt must be a positive time in s, got {decision_dt!r}")
        return math.exp(-decision_dt / self.correlation_s) if self.correlation_s > 0 else 0.0

    def step(
        self, rng: np.random.Generator, previous: np.ndarray | None, shape: tuple[int, ...], carry: float
    ) -> np.ndarray:
        """The next decision's noise after ``previous`` (None: the first, from the stationary law)."""
        shock = rng.standard_normal(shape) * self.std
        return shock if previous is None else carry * previous + math.sqrt(1.0 - carry * carry) * shock

    def sample(self, rng: np.random.Generator, n_decisions: int, action_dim: int, decision_dt: float) -> np.ndarray:
        """``[n_decisions, action_dim]`` noise (half action ranges) for decisions ``decision_dt`` s apart."""
        carry, noise, previous = self.carry(decision_dt), np.zeros((n_decisions, action_dim)), None
        for k in range(n_decisions):
            noise[k] = previous = self.step(rng, previous, (action_dim,), carry)
        return noise


def record_episode(
    policy: Predictor,
    env: gym.Env,
    seed: int,
    *,
    deterministic: bool = False,
    action_seed: int | None = None,
    action_noise: float | CorrelatedNoise = 0.0,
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
        action_noise: noise added to each decision's action, the sum clipped to the bounds: a number is
            white Gaussian noise of that standard deviation in units of half the action range (for agents
            such as TD3 whose policy is deterministic); a ``CorrelatedNoise`` persists over decisions
            (its time step is the env's ``control_dt`` times ``action_repeat``).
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
    if not isinstance(action_noise, CorrelatedNoise):
        action_noise = CorrelatedNoise(float(action_noise))
    carry = action_noise.carry(_decision_dt(env, action_repeat)) if action_noise.correlation_s > 0 else 0.0
    noise: np.ndarray | None = None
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
            if action_noise.std > 0:
                noise = action_noise.step(rng, noise, action.shape, carry)
                action = np.clip(action + noise * (high - low) / 2, low, high).astype(np.float32)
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


def _decision_dt(env: gym.Env, action_repeat: int) -> float:
    """Seconds between the policy's decisions: the env's control step (``control_dt``, or gym's ``dt``) x repeat."""
    step = getattr(env.unwrapped, "control_dt", None) or getattr(env.unwrapped, "dt", None)
    if step is None:
        raise ValueError(
            f"correlated action noise needs the env's control step in s (control_dt or dt); {env} has neither"
        )
    return float(step) * action_repeat


def _action_bounds(env: gym.Env) -> tuple[np.ndarray, np.ndarray]:
    space = env.action_space
    if not isinstance(space, gym.spaces.Box):
        raise TypeError(f"record_episode needs a Box action space (for its bounds), got {type(space).__name__}")
    return space.low, space.high
