"""Shared by the tests of the searches that read a task's structure from its simulator (limits, angle pairs)."""

import contextlib
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np

from mbrl_gym.envs.layout import ObservationLayout
from mbrl_gym.envs.task_spec import load_dm_env


@contextlib.contextmanager
def searched(task: str, seed: int, search: Callable[[Any, ObservationLayout], tuple]) -> Iterator[tuple]:
    """``(env, layout, found)``: ``search`` run on the reset environment of ``task``, checked to restore its state
    and to find something; the environment is closed after the block."""
    domain, name = task.split("-")
    env, _ = load_dm_env(domain, name, seed=seed)
    try:
        env.reset()
        layout = ObservationLayout.from_spec(env.observation_spec())
        state = env.physics.get_state().copy()
        found = search(env, layout)
        np.testing.assert_array_equal(env.physics.get_state(), state)
        assert found, f"{search.__name__} found nothing in {task}"
        yield env, layout, found
    finally:
        env.close()
