"""The actions of an agent that has no model yet: uniform within the bounds, or colored noise along the episode."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from mbrl_gym.planning.noise import colored_noise


class UniformRandomPolicy:
    """Actions drawn uniformly within the bounds, from a seeded generator (the first round's data)."""

    def __init__(self, low: np.ndarray, high: np.ndarray, seed: int):
        self.low, self.high = np.asarray(low, np.float32), np.asarray(high, np.float32)
        self.rng = np.random.default_rng(seed)

    def predict(self, observation: np.ndarray, state: Any = None, episode_start: Any = None, deterministic=False):
        n = len(observation) if np.ndim(observation) == 2 else None
        shape = self.low.shape if n is None else (n, *self.low.shape)
        return self.rng.uniform(self.low, self.high, size=shape).astype(np.float32), state


class ColoredNoisePolicy:
    """Actions of 1/f^beta Gaussian noise along the episode (``planning.noise.colored_noise``), with the per-step
    variance of a uniform draw within the bounds (a third of the half-range squared), clipped to the bounds.

    A sequence of ``block_steps`` actions is drawn at once (the episode's length: noise this correlated is only
    colored over the span it is drawn for) and a new one when it runs out. For one environment.
    """

    def __init__(self, low: np.ndarray, high: np.ndarray, beta: float, block_steps: int, seed: int):
        self.low, self.high = np.asarray(low, np.float32), np.asarray(high, np.float32)
        self.beta, self.block_steps = beta, block_steps
        self.generator = torch.Generator().manual_seed(seed)
        self.block, self.step = np.empty((0, *self.low.shape), np.float32), 0

    def predict(self, observation: np.ndarray, state: Any = None, episode_start: Any = None, deterministic=False):
        if self.step == len(self.block):
            unit = colored_noise(self.beta, 1, self.block_steps, self.low.size, self.generator)[0].numpy()
            middle, half = (self.high + self.low) / 2, (self.high - self.low) / 2
            self.block = (middle + half * np.clip(unit / np.sqrt(3.0), -1, 1)).astype(np.float32)
            self.step = 0
        action = self.block[self.step]
        self.step += 1
        return action, state
