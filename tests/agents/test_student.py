"""The distilled policy's network: its fit, the standardisation folded into SB3's actor, its state."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch

from mbrl_gym.agents.config import DistillConfig
from mbrl_gym.agents.student import Student, build_student

CONFIG = DistillConfig(epochs=60, batch_size=64, learning_rate=3e-3, hidden_sizes=(32, 32))


def bounded_env() -> gym.Env:
    # Asymmetric bounds, so that SB3's [-1, 1] -> [low, high] mapping matters.
    env = gym.make("mbrl_gym/cartpole-swingup-v0", time_limit_s=0.1)
    return gym.wrappers.RescaleAction(env, min_action=np.zeros(1, np.float32), max_action=np.full(1, 4, np.float32))


def states(n: int, seed: int) -> np.ndarray:
    # Scales like cartpole's (velocities ~10x the cosines): the standardisation has work to do.
    return (np.random.default_rng(seed).standard_normal((n, 5)) * [1.0, 0.5, 0.5, 5.0, 10.0]).astype(np.float32)


def teacher(obs: np.ndarray) -> np.ndarray:
    return np.clip(2.0 + 0.3 * obs[:, :1] - 0.1 * obs[:, 3:4], 0.0, 4.0).astype(np.float32)


def test_build_student_is_seeded_and_leaves_torchs_generator_alone():
    before = torch.random.get_rng_state()
    a, b = build_student(bounded_env(), (32, 32), seed=5), build_student(bounded_env(), (32, 32), seed=5)
    assert torch.equal(torch.random.get_rng_state(), before)
    for x, y in zip(a.actor.parameters(), b.actor.parameters(), strict=True):
        assert torch.equal(x, y)
    assert [m.out_features for m in a.actor.mu if isinstance(m, torch.nn.Linear)] == [32, 32, 1]


def test_the_fitted_student_acts_like_the_teacher_through_sb3s_predict():
    student = Student(build_student(bounded_env(), CONFIG.hidden_sizes, seed=0), CONFIG.learning_rate)
    obs = states(2000, seed=0)
    loss, updates = student.fit(obs, teacher(obs), CONFIG, iteration=0, writer=None, step=0)
    assert updates == CONFIG.epochs * int(np.ceil(2000 / CONFIG.batch_size)) and loss < 2e-3
    held_out = states(200, seed=1)
    predicted, _ = student.model.predict(held_out, deterministic=True)
    assert float(np.sqrt(np.mean((predicted - teacher(held_out)) ** 2))) < 0.1  # 2.5% of the range
    # The export folds the standardisation into SB3's first layer: its actor on raw states is the net on standardised.
    x = torch.as_tensor(held_out)
    with torch.no_grad():
        torch.testing.assert_close(
            student.model.actor.mu(x), student.net(student.standardizer.normalize(x)), rtol=1e-5, atol=1e-5
        )
    # scale is SB3's scale_action: the env's units to the actor's [-1, 1].
    np.testing.assert_allclose(student.scale(np.array([[0.0], [2.0], [4.0]])).numpy(), [[-1.0], [0.0], [1.0]])


def test_the_state_round_trips_and_reinit_draws_fresh_weights_from_its_seed():
    student = Student(build_student(bounded_env(), CONFIG.hidden_sizes, seed=0), CONFIG.learning_rate)
    obs = states(500, seed=2)
    student.fit(obs, teacher(obs), CONFIG.replace(epochs=5), iteration=0, writer=None, step=0)
    other = Student(build_student(bounded_env(), CONFIG.hidden_sizes, seed=9), CONFIG.learning_rate)
    other.load_state(student.state())
    x = torch.as_tensor(states(50, seed=3))
    with torch.no_grad():
        torch.testing.assert_close(other.model.actor.mu(x), student.model.actor.mu(x))
    first = [p.detach().clone() for p in student.net.parameters()]
    student.reinit(7)
    again = [p.detach().clone() for p in student.net.parameters()]
    student.reinit(7)
    assert all(torch.equal(a, b) for a, b in zip(again, student.net.parameters(), strict=True))
    assert not all(torch.equal(a, b) for a, b in zip(first, again, strict=True))
    assert student.fitted  # the standardisation is kept across reinit


def test_a_non_finite_loss_names_the_learning_rate():
    student = Student(build_student(bounded_env(), CONFIG.hidden_sizes, seed=0), 1e3)
    obs = states(200, seed=4)
    obs[0, 0] = np.inf
    with pytest.raises(RuntimeError, match="lower DistillConfig.learning_rate"):
        student.fit(obs, teacher(obs), CONFIG.replace(epochs=2), iteration=0, writer=None, step=0)
