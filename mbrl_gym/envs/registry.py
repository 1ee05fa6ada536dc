"""Registers every dm_control suite task as a Gymnasium id ``mbrl_gym/<domain>-<task>-v0``."""

from __future__ import annotations

import gymnasium as gym
from dm_control import suite

from mbrl_gym.envs.task_spec import env_id

ENTRY_POINT = "mbrl_gym.envs.dmc_env:DMCEnv"


def register_envs() -> list[str]:
    """Register all suite tasks (idempotent) and return their ids.

    Entry points are strings and kwargs plain JSON, so ``env.spec.to_json()`` works (Minari
    stores the spec). No ``max_episode_steps`` is set: the episode length depends on the
    control step, so the environment truncates itself.
    """
    ids = []
    for domain, task in suite.ALL_TASKS:
        id_ = env_id(domain, task)
        if id_ not in gym.registry:
            gym.register(id=id_, entry_point=ENTRY_POINT, kwargs={"domain_name": domain, "task_name": task})
        ids.append(id_)
    return ids


def registered_env_ids() -> list[str]:
    """Every registered mbrl_gym id, in suite order."""
    return [env_id(d, t) for d, t in suite.ALL_TASKS]
