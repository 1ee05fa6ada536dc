"""Reacher: ``position`` (2 joint angles), ``to_target`` (x, y), ``velocity`` (2)."""

from __future__ import annotations

import numpy as np

from mbrl_gym.common.array_ops import Array, norm, tolerance
from mbrl_gym.envs.observers import BatchedFields, register_observer
from mbrl_gym.envs.rewards import RewardContext, TaskReward, register_reward


class ReacherReward(TaskReward):
    """Surrogate reach: 1 with the fingertip inside the target (dm_control's sparse goal), falling
    linearly with the distance to the target's edge outside it, to 0 at 0.4 m.

    dm_control's reward is a 0/1 indicator of a target a few centimetres wide, so a planner on it sees
    no difference between plans that miss by 1 cm and by 30 cm: a learned model that is nearly right
    plans blind until a sampled plan happens to end inside the target. The linear fall-off keeps the
    same slope at every distance (a Gaussian's flattens near the target, where the precision matters),
    and 0.4 m is about the largest fingertip-to-target distance the arena allows (the arm reaches
    0.22 m, targets sit up to 0.2 m from its base).
    """

    kind = "surrogate"
    description = "surrogate: 1 with the fingertip in the target, falling linearly to 0 at 0.4 m from it"
    margin_m = 0.4

    def __init__(self, ctx: RewardContext):
        super().__init__(ctx.layout, ctx.action_dim)
        # The task resizes the target at every episode start, so read the task's size, not the model's.
        self.radii = float(ctx.dm_task._target_size) + float(ctx.physics.named.model.geom_size["finger", 0])

    def compute(self, next_obs: Array, action: Array) -> Array:
        distance = norm(self.obs(next_obs, "to_target"))
        return tolerance(distance, (0.0, self.radii), margin=self.margin_m, sigmoid="linear", value_at_margin=0.0)


register_reward("reacher", "easy", "hard")(ReacherReward)


@register_observer("reacher", "easy", "hard", fields=("qpos", "qvel", "geom_xpos"))
def observe(f: BatchedFields) -> dict[str, np.ndarray]:
    to_target = f.geom("geom_xpos", "target")[:, :2] - f.geom("geom_xpos", "finger")[:, :2]
    return {"position": f["qpos"], "to_target": to_target, "velocity": f["qvel"]}
