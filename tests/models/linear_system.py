"""A closed-form system for model tests: a damped oscillator, x' = x + dt (A x + B u)."""

import numpy as np

from mbrl_gym.models import Trajectories

A = np.array([[0.0, 1.0], [-4.0, -0.3]])
B = np.array([[0.0], [1.0]])


def oscillator(n_episodes=12, steps=120, dt=0.01, seed=0) -> Trajectories:
    rng = np.random.default_rng(seed)
    obs, act = [], []
    for _ in range(n_episodes):
        x = rng.normal(size=2)
        xs, us, u = [x], [], 0.0
        for _ in range(steps):
            u = float(np.clip(0.9 * u + 0.4 * rng.normal(), -1, 1))
            x = x + dt * (A @ x + B[:, 0] * u)
            xs.append(x)
            us.append([u])
        obs.append(np.array(xs, np.float32))
        act.append(np.array(us, np.float32))
    return Trajectories(obs, act, dt)
