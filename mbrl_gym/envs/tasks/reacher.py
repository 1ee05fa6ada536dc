"""Reacher: ``position`` (2 joint angles), ``to_target`` (x, y), ``velocity`` (2)."""

from __future__ import annotations

import numpy as np

from mbrl_gym.common.array_ops import Array, norm, tolerance
from mbrl_gym.envs.observers import BatchedFields, register_observer
from mbrl_gym.envs.rewards import RewardContext, TaskReward, register_reward


class ReacherReward(TaskReward):
    """dm_control's reacher reward, exact: finger within the target (sparse indicator)."""

    description = "finger touching the target (sparse indicator)"

    def __init__(self, ctx: RewardContext):
        super().__init__(ctx.layout, ctx.action_dim)
        # The task resizes the target at every episode start, so read the task's size, not the model's.
        self.radii = float(ctx.dm_task._target_size) + float(ctx.physics.named.model.geom_size["finger", 0])

    def compute(self, next_obs: Array, action: Array) -> Array:
        return tolerance(norm(self.obs(next_obs, "to_target")), (0.0, self.radii))


register_reward("reacher", "easy", "hard")(ReacherReward)


@register_observer("reacher", "easy", "hard", fields=("qpos", "qvel", "geom_xpos"))
def observe(f: BatchedFields) -> dict[str, np.ndarray]:
    to_target = f.geom("geom_xpos", "target")[:, :2] - f.geom("geom_xpos", "finger")[:, :2]
    return {"position": f["qpos"], "to_target": to_target, "velocity": f["qvel"]}
