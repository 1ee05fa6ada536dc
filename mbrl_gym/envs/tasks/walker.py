"""Walker: ``orientations`` = (xx, xz) of the 7 bodies' rotations, ``height`` = torso z,
``velocity`` = qvel [rootz, rootx, rooty, 6 joints]."""

from __future__ import annotations

import numpy as np
from dm_control.suite import walker as dm_walker

from mbrl_gym.common.array_ops import Array, tolerance
from mbrl_gym.envs.observers import XX, XZ, BatchedFields, register_observer
from mbrl_gym.envs.rewards import RewardContext, TaskReward, register_reward


class WalkerReward(TaskReward):
    """dm_control's walker reward on observations.

    Standing (torso height and uprightness) is exact: the walker is planar, so the torso's
    ``zz`` rotation entry equals its ``xx`` entry, which is the first orientation. Walking and
    running reward the horizontal velocity of the whole-body centre of mass, which the
    observation lacks; here the torso's own x velocity (``velocity[1]``, the root slide joint)
    stands in for it. The two agree on average over a gait but differ step by step, so for
    walk/run ``info["task_reward"]`` (dm_control's) is what scores are reported on.
    """

    def __init__(self, ctx: RewardContext):
        super().__init__(ctx.layout, ctx.action_dim)
        self.move_speed = float(ctx.dm_task._move_speed)
        self.stand_height = dm_walker._STAND_HEIGHT
        self.kind = "exact" if self.move_speed == 0 else "approx"
        self.description = (
            "torso height and uprightness (exact)"
            if self.move_speed == 0
            else f"stand x forward speed >= {self.move_speed} m/s, torso velocity for the centre-of-mass velocity"
        )

    def compute(self, next_obs: Array, action: Array) -> Array:
        return self.reward_given_velocity(next_obs, self.obs(next_obs, "velocity")[..., 1])

    def reward_given_velocity(self, next_obs: Array, horizontal_velocity: Array) -> Array:
        """The reward with the forward velocity supplied (dm_control uses the centre of mass's)."""
        height = self.obs(next_obs, "height")[..., 0]
        torso_upright = self.obs(next_obs, "orientations")[..., 0]
        standing = tolerance(height, bounds=(self.stand_height, float("inf")), margin=self.stand_height / 2)
        stand_reward = (3 * standing + (1 + torso_upright) / 2) / 4
        if self.move_speed == 0:
            return stand_reward
        move_reward = tolerance(
            horizontal_velocity,
            bounds=(self.move_speed, float("inf")),
            margin=self.move_speed / 2,
            value_at_margin=0.5,
            sigmoid="linear",
        )
        return stand_reward * (5 * move_reward + 1) / 6


register_reward("walker", "stand", "walk", "run")(WalkerReward)


@register_observer("walker", "stand", "walk", "run", fields=("qvel", "xpos", "xmat"))
def observe(f: BatchedFields) -> dict[str, np.ndarray]:
    orientations = f["xmat"][:, 1:][:, :, [XX, XZ]].reshape(f["xmat"].shape[0], -1)
    return {"orientations": orientations, "height": f.body("xpos", "torso")[:, 2], "velocity": f["qvel"]}
