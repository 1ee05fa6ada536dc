"""Pendulum: ``orientation`` = (zz, xz) of the pole, ``velocity`` (1)."""

from __future__ import annotations

import numpy as np
from dm_control.suite import pendulum as dm_pendulum

from mbrl_gym.common.array_ops import Array, tolerance
from mbrl_gym.envs.observers import XZ, ZZ, BatchedFields, register_observer
from mbrl_gym.envs.rewards import RewardContext, TaskReward, register_reward


class PendulumReward(TaskReward):
    """dm_control's pendulum swing-up reward, exact: pole within 30 degrees of upright."""

    description = "pole within 30 degrees of upright (sparse indicator)"

    def __init__(self, ctx: RewardContext):
        super().__init__(ctx.layout, ctx.action_dim)
        self.cosine_bound = float(dm_pendulum._COSINE_BOUND)

    def compute(self, next_obs: Array, action: Array) -> Array:
        return tolerance(self.obs(next_obs, "orientation")[..., 0], (self.cosine_bound, 1.0))


register_reward("pendulum", "swingup")(PendulumReward)


@register_observer("pendulum", "swingup", fields=("qvel", "xmat"))
def observe(f: BatchedFields) -> dict[str, np.ndarray]:
    return {"orientation": f.body("xmat", "pole")[:, [ZZ, XZ]], "velocity": f["qvel"]}
