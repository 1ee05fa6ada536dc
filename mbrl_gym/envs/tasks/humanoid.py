"""Humanoid: ``joint_angles`` (21), ``head_height`` (1), ``extremities`` (12), ``torso_vertical``
(zx, zy, zz), ``com_velocity`` (3), ``velocity`` (27)."""

from __future__ import annotations

import numpy as np
from dm_control.suite import humanoid as dm_humanoid

from mbrl_gym.common.array_ops import Array, norm, tolerance
from mbrl_gym.envs.observers import ZX, ZY, ZZ, BatchedFields, register_observer
from mbrl_gym.envs.rewards import RewardContext, TaskReward, register_reward


class HumanoidReward(TaskReward):
    """dm_control's humanoid reward, exact: every quantity it uses is in the observation."""

    def __init__(self, ctx: RewardContext):
        super().__init__(ctx.layout, ctx.action_dim)
        self.move_speed = float(ctx.dm_task._move_speed)
        self.stand_height = dm_humanoid._STAND_HEIGHT
        self.description = (
            "head high, torso upright, small control, not moving"
            if self.move_speed == 0
            else f"head high, torso upright, small control, moving at >= {self.move_speed} m/s"
        )

    def compute(self, next_obs: Array, action: Array) -> Array:
        head_height = self.obs(next_obs, "head_height")[..., 0]
        torso_upright = self.obs(next_obs, "torso_vertical")[..., 2]
        com_velocity = self.obs(next_obs, "com_velocity")[..., 0:2]
        standing = tolerance(head_height, bounds=(self.stand_height, float("inf")), margin=self.stand_height / 4)
        upright = tolerance(torso_upright, bounds=(0.9, float("inf")), sigmoid="linear", margin=1.9, value_at_margin=0)
        small_control = tolerance(action, margin=1, value_at_margin=0, sigmoid="quadratic").mean(-1)
        small_control = (4 + small_control) / 5
        if self.move_speed == 0:
            dont_move = tolerance(com_velocity, margin=2).mean(-1)
            return small_control * standing * upright * dont_move
        move = tolerance(
            norm(com_velocity),
            bounds=(self.move_speed, float("inf")),
            margin=self.move_speed,
            value_at_margin=0,
            sigmoid="linear",
        )
        return small_control * standing * upright * (5 * move + 1) / 6


register_reward("humanoid", "stand", "walk", "run")(HumanoidReward)


@register_observer("humanoid", "stand", "walk", "run", fields=("qpos", "qvel", "xpos", "xmat", "sensordata"))
def observe(f: BatchedFields) -> dict[str, np.ndarray]:
    torso_frame = f.body("xmat", "torso").reshape(-1, 3, 3)
    torso_pos = f.body("xpos", "torso")
    extremities = [
        np.einsum("bi,bij->bj", f.body("xpos", side + limb) - torso_pos, torso_frame)
        for side in ("left_", "right_")
        for limb in ("hand", "foot")
    ]
    return {
        "joint_angles": f["qpos"][:, 7:],
        "head_height": f.body("xpos", "head")[:, 2],
        "extremities": np.concatenate(extremities, axis=1),
        "torso_vertical": f.body("xmat", "torso")[:, [ZX, ZY, ZZ]],
        "com_velocity": f.sensor("torso_subtreelinvel"),
        "velocity": f["qvel"],
    }
