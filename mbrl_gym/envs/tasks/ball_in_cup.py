"""Ball in cup: ``position`` = [cup x, cup z, ball x, ball z] (slide joints), ``velocity`` likewise."""

from __future__ import annotations

import math

import numpy as np

from mbrl_gym.common.array_ops import Array, clip, namespace, norm, tolerance
from mbrl_gym.envs.observers import BatchedFields, register_observer
from mbrl_gym.envs.rewards import RewardContext, TaskReward, register_reward


class BallInCupReward(TaskReward):
    """Surrogate catch: 1 with the ball inside the cup's target box (dm_control's sparse goal), and
    outside it a Gaussian in the Euclidean distance from the ball centre to that box.

    The target box is the ``target`` site shrunk by the ball radius, exactly dm_control's
    ``in_target`` test; its position follows from the slide joints, so it is affine in the
    observation with offsets read from the model.

    Option ``rim_path`` (1: on) measures the distance along the way a ball can take into the cup: from
    anywhere but straight above the target box, first to the nearest point that clears the rim over the
    box's opening, then down into the box. A ball pressed under the cup's bottom or against its wall is
    then a rim's detour from the goal (about 0.2 m), not the few centimetres of the straight line
    through the wall: a planner on a learned model that lets the ball pass through the cup is no longer
    drawn to park it beneath. The reward is still 1 exactly where dm_control's is.

    Option ``margin_m`` (m) is the distance where the Gaussian has fallen to 0.1 (default 0.3). Over the
    rim a ball hanging at rest is 0.5 m from the cup, where the default pays 0.002 per step and 0.5 m
    pays 0.1; a wider margin also pays more for every state short of the cup (docs/results.md measures
    0.5 m on ball_in_cup's learned models: it did not help them).
    """

    kind = "surrogate"
    description = "surrogate: 1 with the ball in the cup, Gaussian in its distance to the cup (0.1 at 0.3 m)"
    margin_m = 0.3
    option_help = {
        "rim_path": "1: the distance to the cup runs over its rim (a ball under the cup or beside its wall is "
        "far from the goal); 0 (default): the straight line, the paper's",
        "margin_m": "distance to the cup in m where the Gaussian falls to 0.1 (default 0.3)",
    }

    def __init__(self, ctx: RewardContext, rim_path: float | None = None, margin_m: float | None = None):
        super().__init__(ctx.layout, ctx.action_dim)
        model = ctx.physics.named.model
        xz = [0, 2]
        # Target minus ball in world coordinates, at zero joint positions.
        self.offset = (model.body_pos["cup"][xz] + model.site_pos["target"][xz] - model.body_pos["ball"][xz]).astype(
            np.float64
        )
        self.half_size = (model.site_size["target"][xz] - model.geom_size["ball"][0]).astype(np.float64)
        if rim_path not in (None, 0, 1):
            raise ValueError(f"ball_in_cup-catch's rim_path is 1 (on) or 0 (off), got {rim_path!r}")
        self.rim_path = bool(rim_path)
        if margin_m is not None:
            if not (math.isfinite(margin_m) and margin_m > 0):
                raise ValueError(f"ball_in_cup-catch's margin_m must be a positive distance in m, got {margin_m!r}")
            self.margin_m = float(margin_m)
        over = " over the rim" if self.rim_path else ""
        self.description = (
            f"surrogate: 1 with the ball in the cup, Gaussian in its distance to the cup{over} "
            f"(0.1 at {self.margin_m:g} m)"
        )
        # In the cup's frame: the target box's centre (the ball centre there is this minus target-minus-ball).
        target = model.site_pos["target"][xz].astype(np.float64)
        self.target_in_cup = (float(target[0]), float(target[1]))
        self.column_half_width = float(self.half_size[0])
        self.column_floor = float(target[1] - self.half_size[1])
        self.box_top = float(target[1] + self.half_size[1])
        # A ball centre clears the rim (the top of the vertical wall capsule) by its own radius and the capsule's.
        wall = "cup_part_4"
        rim_top = float(model.geom_pos[wall][2] + model.geom_size[wall][1])
        self.clear_height = rim_top + float(model.geom_size[wall][0] + model.geom_size["ball"][0])

    def compute(self, next_obs: Array, action: Array) -> Array:
        position = self.obs(next_obs, "position")
        ball_to_target = position[..., 0:2] - position[..., 2:4]
        offset, half_size = self.offset, self.half_size
        if not isinstance(ball_to_target, np.ndarray):
            offset = ball_to_target.new_tensor(offset)
            half_size = ball_to_target.new_tensor(half_size)
        target_minus_ball = ball_to_target + offset
        distance = norm(clip(abs(target_minus_ball) - half_size, 0.0, float("inf")))
        if self.rim_path:
            distance = self._over_the_rim(target_minus_ball, distance)
        return tolerance(distance, margin=self.margin_m)

    def _over_the_rim(self, target_minus_ball: Array, straight: Array) -> Array:
        """The straight distance in or above the target box, elsewhere the way over the rim."""
        x = self.target_in_cup[0] - target_minus_ball[..., 0]  # the ball centre in the cup's frame
        z = self.target_in_cup[1] - target_minus_ball[..., 1]
        w = self.column_half_width
        entry_x = clip(x, -w, w)
        entry_z = clip(z, self.clear_height, float("inf"))
        to_entry = ((x - entry_x) ** 2 + (z - entry_z) ** 2) ** 0.5
        around = to_entry + (entry_z - self.box_top)
        above_box = (entry_x == x) & (z >= self.column_floor)  # x within the column: clipping left it
        return namespace(straight).where(above_box, straight, around)


register_reward("ball_in_cup", "catch")(BallInCupReward)


@register_observer("ball_in_cup", "catch", fields=("qpos", "qvel"))
def observe(f: BatchedFields) -> dict[str, np.ndarray]:
    return {"position": f["qpos"], "velocity": f["qvel"]}
