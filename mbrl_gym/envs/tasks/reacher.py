"""Reacher: ``position`` (2 joint angles), ``to_target`` (x, y), ``velocity`` (2)."""

from __future__ import annotations

import numpy as np

from mbrl_gym.common.array_ops import Array, norm, tolerance
from mbrl_gym.envs.observers import BatchedFields, register_observer
from mbrl_gym.envs.rewards import RewardContext, TaskReward, register_reward


class ReacherReward(TaskReward):
    """Surrogate reach: half dm_control's sparse reward (the fingertip inside the target), half a dense
    term falling linearly with the fingertip's distance to the target's centre, from 1 there to 0 at 0.4 m.

    dm_control's reward is a 0/1 indicator of a target a few centimetres wide, so a planner on it sees
    no difference between plans that miss by 1 cm and by 30 cm: a learned model that is nearly right
    plans blind until a sampled plan happens to end inside the target. The dense half gives every
    distance the same slope (a Gaussian's flattens near the target, where precision matters) and
    keeps pulling towards the centre inside the target; the sparse half makes the inside worth twice
    the nearest outside, so plans do not settle for hovering at the edge (a dense term alone cost the
    true-model planner 9% of dm_control's score on reacher-hard, its fingertip lingering just
    outside). 0.4 m is about the farthest the fingertip can be from a target (the arm reaches 0.22 m,
    targets sit up to 0.2 m from its base).
    """

    kind = "surrogate"
    description = "surrogate: (in the target + linear in the distance to its centre, 0 at 0.4 m) / 2"
    margin_m = 0.4

    def __init__(self, ctx: RewardContext):
        super().__init__(ctx.layout, ctx.action_dim)
        # The task resizes the target at every episode start, so read the task's size, not the model's.
        self.radii = float(ctx.dm_task._target_size) + float(ctx.physics.named.model.geom_size["finger", 0])

    def compute(self, next_obs: Array, action: Array) -> Array:
        distance = norm(self.obs(next_obs, "to_target"))
        in_target = tolerance(distance, (0.0, self.radii))
        closeness = tolerance(distance, margin=self.margin_m, sigmoid="linear", value_at_margin=0.0)
        return 0.5 * (in_target + closeness)


register_reward("reacher", "easy", "hard")(ReacherReward)


@register_observer("reacher", "easy", "hard", fields=("qpos", "qvel", "geom_xpos"))
def observe(f: BatchedFields) -> dict[str, np.ndarray]:
    to_target = f.geom("geom_xpos", "target")[:, :2] - f.geom("geom_xpos", "finger")[:, :2]
    return {"position": f["qpos"], "to_target": to_target, "velocity": f["qvel"]}
