"""Ball in cup: ``position`` = [cup x, cup z, ball x, ball z] (slide joints), ``velocity`` likewise."""

from __future__ import annotations

import numpy as np

from mbrl_gym.common.array_ops import Array, clip, norm, tolerance
from mbrl_gym.envs.observers import BatchedFields, register_observer
from mbrl_gym.envs.rewards import RewardContext, TaskReward, register_reward


class BallInCupReward(TaskReward):
    """Surrogate catch: 1 with the ball inside the cup's target box (dm_control's sparse goal), and
    outside it a Gaussian in the Euclidean distance from the ball centre to that box.

    The target box is the ``target`` site shrunk by the ball radius, exactly dm_control's
    ``in_target`` test; its position follows from the slide joints, so it is affine in the
    observation with offsets read from the model.
    """

    kind = "surrogate"
    description = "surrogate: 1 with the ball in the cup, Gaussian in its distance to the cup (0.1 at 0.3 m)"
    margin_m = 0.3

    def __init__(self, ctx: RewardContext):
        super().__init__(ctx.layout, ctx.action_dim)
        model = ctx.physics.named.model
        xz = [0, 2]
        # Target minus ball in world coordinates, at zero joint positions.
        self.offset = (model.body_pos["cup"][xz] + model.site_pos["target"][xz] - model.body_pos["ball"][xz]).astype(
            np.float64
        )
        self.half_size = (model.site_size["target"][xz] - model.geom_size["ball"][0]).astype(np.float64)

    def compute(self, next_obs: Array, action: Array) -> Array:
        position = self.obs(next_obs, "position")
        ball_to_target = position[..., 0:2] - position[..., 2:4]
        offset, half_size = self.offset, self.half_size
        if not isinstance(ball_to_target, np.ndarray):
            offset = ball_to_target.new_tensor(offset)
            half_size = ball_to_target.new_tensor(half_size)
        outside = clip(abs(ball_to_target + offset) - half_size, 0.0, float("inf"))
        return tolerance(norm(outside), margin=self.margin_m)


register_reward("ball_in_cup", "catch")(BallInCupReward)


@register_observer("ball_in_cup", "catch", fields=("qpos", "qvel"))
def observe(f: BatchedFields) -> dict[str, np.ndarray]:
    return {"position": f["qpos"], "velocity": f["qvel"]}
