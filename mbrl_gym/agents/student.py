"""The distilled policy: an SB3 TD3 actor fitted to a teacher's actions (``build_student``, ``Student``), and
the time one ``predict`` of it takes against its teacher's (``time_predict``).

The student is the actor of an SB3 ``TD3`` (a deterministic MLP squashed by tanh to [-1, 1], which
``predict`` maps to the env's bounds), so ``TD3.load(path).predict(obs, deterministic=True)`` runs it
with no planner and no mbrl_gym code. TD3 is the SB3 class whose policy is exactly a deterministic
actor; SAC or PPO would carry a Gaussian head that cloning leaves untrained.
"""

from __future__ import annotations

import copy
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np
import torch
from torch import nn

from mbrl_gym.agents.config import DistillConfig
from mbrl_gym.data.rollout import Predictor
from mbrl_gym.data.wrappers import derive_seed
from mbrl_gym.models.ensemble import Standardizer

if TYPE_CHECKING:
    from stable_baselines3 import TD3


def build_student(env: gym.Env, hidden_sizes: Sequence[int], seed: int) -> TD3:
    """A CPU ``TD3("MlpPolicy", env)`` whose actor has ``hidden_sizes``, with weights drawn from ``seed``.

    TD3's actor is deterministic and ends in tanh; SB3 maps its [-1, 1] output to the env's bounds
    (``unscale_action``: ``low + (a + 1) / 2 * (high - low)``), so cloning fits it to the teacher's actions
    scaled the other way. Torch's global generator is left as it was.
    """
    from stable_baselines3 import TD3

    # TD3(seed=...) would reseed Python's, NumPy's and torch's global generators; seed only the init here.
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return TD3("MlpPolicy", env, policy_kwargs={"net_arch": list(hidden_sizes)}, device="cpu", verbose=0)


class Student:
    """The actor being trained: SB3's actor MLP on standardised observations, its optimizer and statistics.

    The MLP is trained on ``(obs - mean) / std`` (cartpole's velocities are ~10x its cosines); the
    standardisation is folded into the first layer of the SB3 actor on export, so the saved policy is a
    plain ``MlpPolicy`` that needs no wrapper to load. The statistics are fitted once, on the first
    fit's data (the teacher's states), and kept, so a warm-started network keeps the inputs it learned.
    """

    def __init__(self, model: TD3, learning_rate: float):
        self.model = model
        self.net: nn.Sequential = copy.deepcopy(model.actor.mu)
        obs_dim = int(model.observation_space.shape[0])  # type: ignore[index]
        self.standardizer = Standardizer(obs_dim)
        self.fitted = False
        self.learning_rate = learning_rate
        self.optimizer = torch.optim.Adam(self.net.parameters(), lr=learning_rate)
        space = model.action_space
        self.low = torch.as_tensor(space.low, dtype=torch.float32)  # type: ignore[attr-defined]
        self.high = torch.as_tensor(space.high, dtype=torch.float32)  # type: ignore[attr-defined]

    def reinit(self, seed: int) -> None:
        """Fresh weights drawn from ``seed`` (PyTorch's default init, as SB3 builds) and a fresh optimizer; the
        standardisation is kept. Torch's global generator is left as it was."""
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            for layer in self.net.modules():
                if isinstance(layer, nn.Linear):
                    layer.reset_parameters()
        self.optimizer = torch.optim.Adam(self.net.parameters(), lr=self.learning_rate)

    def scale(self, actions: np.ndarray) -> torch.Tensor:
        """Env-unit actions as the actor's [-1, 1] outputs (SB3's ``scale_action``)."""
        a = torch.as_tensor(actions, dtype=torch.float32)
        return 2.0 * (a - self.low) / (self.high - self.low) - 1.0

    def fit(
        self,
        obs: np.ndarray,
        actions: np.ndarray,
        config: DistillConfig,
        iteration: int,
        writer: Any,
        step: int,
        candidate: int = 0,
    ) -> tuple[float, int]:
        """``config.epochs`` passes of MSE to the scaled ``actions``; returns the last epoch's mean loss and the
        updates made. Minibatches come from a generator seeded by (seed, iteration, candidate), so a redone
        iteration repeats its fit exactly."""
        x = torch.as_tensor(obs, dtype=torch.float32)
        y = self.scale(actions)
        if not self.fitted:
            self.standardizer.fit(x)
            self.fitted = True
        x = self.standardizer.normalize(x)
        generator = torch.Generator().manual_seed(derive_seed(config.seed, iteration, candidate, 0))
        self.net.train()
        updates, epoch_loss = 0, float("nan")
        for _ in range(config.epochs):
            order = torch.randperm(len(x), generator=generator)
            total = 0.0
            for batch in order.split(config.batch_size):
                loss = torch.mean((self.net(x[batch]) - y[batch]) ** 2)
                self.optimizer.zero_grad(set_to_none=True)
                loss.backward()
                self.optimizer.step()
                total += float(loss.detach()) * len(batch)
                updates += 1
            epoch_loss = total / len(x)
            if writer is not None:
                writer.add_scalar("distill/bc_loss", epoch_loss, step + updates)
        if not math.isfinite(epoch_loss):
            raise RuntimeError(
                f"the behaviour-cloning loss became {epoch_loss} in iteration {iteration}; lower "
                f"DistillConfig.learning_rate (now {config.learning_rate})"
            )
        self.export()
        return epoch_loss, updates

    def export(self) -> None:
        """Write the trained network into the SB3 actor (and its target), the standardisation folded in:
        ``W ((x - m) / s) + b = (W / s) x + (b - (W / s) m)``."""
        state = {k: v.detach().clone() for k, v in self.net.state_dict().items()}
        first = next(k for k in state if k.endswith("weight"))
        bias = first[: -len("weight")] + "bias"
        weight = state[first] / self.standardizer.std
        state[bias] = state[bias] - weight @ self.standardizer.mean
        state[first] = weight
        self.model.actor.mu.load_state_dict(state)
        self.model.actor_target.load_state_dict(self.model.actor.state_dict())

    def state(self) -> dict[str, Any]:
        return {
            "net": self.net.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "standardizer": self.standardizer.state_dict(),
            "fitted": self.fitted,
        }

    def load_state(self, state: dict[str, Any]) -> None:
        self.net.load_state_dict(state["net"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.standardizer.load_state_dict(state["standardizer"])
        self.fitted = bool(state["fitted"])
        self.export()


@dataclass
class PredictTimings:
    """Median wall time of one ``predict`` call (one observation per call, as an env loop makes them).

    Attributes:
        student_s: the student's median, seconds per call.
        teacher_s: the teacher's median, seconds per call.
        calls: timed calls of each (after one untimed warm-up call).
    """

    student_s: float
    teacher_s: float
    calls: int

    @property
    def speedup(self) -> float:
        """How many times faster the student's ``predict`` is than the teacher's."""
        return self.teacher_s / self.student_s if self.student_s > 0 else math.inf

    def to_dict(self) -> dict[str, float]:
        return {
            "student_s": self.student_s,
            "teacher_s": self.teacher_s,
            "speedup": self.speedup,
            "calls": self.calls,
        }


def time_predict(student: Predictor, teacher: Predictor, observations: np.ndarray) -> PredictTimings:
    """Median wall time of ``predict`` for ``student`` and ``teacher`` on the same observations, one per call.

    Args:
        student, teacher: anything with SB3's ``predict``.
        observations: ``[N, obs_dim]``, in the order of an episode: the teacher is called along them with
            ``episode_start`` at the first, so a planner warm-starts as it does in an env loop. The first call
            of each is a warm-up and not timed, so ``N >= 2``.
    """
    obs = np.asarray(observations, dtype=np.float32)
    if obs.ndim != 2 or len(obs) < 2:
        raise ValueError(f"time_predict needs observations [N >= 2, obs_dim], got shape {obs.shape}")

    def median_call(policy: Predictor, with_starts: bool) -> float:
        times = []
        for i, o in enumerate(obs):
            started = time.perf_counter()
            if with_starts:
                policy.predict(o, episode_start=np.array([i == 0]), deterministic=True)
            else:
                policy.predict(o, deterministic=True)
            elapsed = time.perf_counter() - started
            if i > 0:
                times.append(elapsed)
        return float(np.median(times))

    return PredictTimings(median_call(student, False), median_call(teacher, True), len(obs) - 1)
