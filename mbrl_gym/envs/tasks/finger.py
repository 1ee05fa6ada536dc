"""Finger: ``position`` = [proximal, distal, tip x, tip z], ``velocity`` = [proximal, distal, hinge],
``touch`` (2); the turn tasks add ``target_position`` (2) and ``dist_to_target`` (1, signed)."""

from __future__ import annotations

import math

import mujoco
import numpy as np
from dm_control.suite import finger as dm_finger

from mbrl_gym.common.array_ops import Array, tolerance
from mbrl_gym.envs.observers import BatchedFields, register_observer
from mbrl_gym.envs.rewards import RewardContext, TaskReward, register_reward


class FingerSpinReward(TaskReward):
    """Surrogate spin: 1 at hinge velocity <= -15 rad/s (dm_control's sparse goal), linear to 0 at rest.

    The distance to the goal set is ``hinge_velocity + 15`` rad/s; the reward falls linearly
    over a margin of 15 rad/s, so it equals ``clip(-hinge_velocity / 15, 0, 1)``.

    Option ``spin_velocity`` (rad/s) moves the speed where the reward reaches 1. Above dm_control's
    15 it is a planning objective with a margin: a planner on a learned model that aims at exactly
    15 rad/s spends the steps where the model's error puts the spinner under it at dm_control's 0.
    """

    kind = "surrogate"
    description = "surrogate: 1 at hinge velocity <= -15 rad/s, falling linearly to 0 at rest"
    option_help = {
        "spin_velocity": "spinner speed in rad/s where the reward reaches 1 (dm_control's goal: 15); above 15 the "
        "planner aims with a margin over dm_control's threshold"
    }

    def __init__(self, ctx: RewardContext, spin_velocity: float | None = None):
        super().__init__(ctx.layout, ctx.action_dim)
        self.spin_velocity = float(dm_finger._SPIN_VELOCITY if spin_velocity is None else spin_velocity)
        if not (math.isfinite(self.spin_velocity) and self.spin_velocity > 0):
            raise ValueError(f"finger-spin's spin_velocity must be a positive speed in rad/s, got {spin_velocity!r}")
        if spin_velocity is not None:
            self.description = (
                f"surrogate: 1 at hinge velocity <= -{self.spin_velocity:g} rad/s, falling linearly to 0 at rest"
            )

    def compute(self, next_obs: Array, action: Array) -> Array:
        hinge_velocity = self.obs(next_obs, "velocity")[..., 2]
        return tolerance(
            hinge_velocity,
            bounds=(-float("inf"), -self.spin_velocity),
            margin=self.spin_velocity,
            sigmoid="linear",
            value_at_margin=0.0,
        )


class FingerTurnReward(TaskReward):
    """Surrogate turn: 1 with the tip inside the target (dm_control's sparse goal), Gaussian in the
    signed distance to the target surface outside it."""

    kind = "surrogate"
    description = "surrogate: 1 with the tip in the target, Gaussian in the distance to it (0.1 at 0.2 m)"
    margin_m = 0.2

    def __init__(self, ctx: RewardContext):
        super().__init__(ctx.layout, ctx.action_dim)

    def compute(self, next_obs: Array, action: Array) -> Array:
        distance = self.obs(next_obs, "dist_to_target")[..., 0]
        return tolerance(distance, bounds=(-float("inf"), 0.0), margin=self.margin_m)


register_reward("finger", "spin")(FingerSpinReward)
register_reward("finger", "turn_easy", "turn_hard")(FingerTurnReward)


def _xz(values: np.ndarray) -> np.ndarray:
    return values[:, [0, 2]]


def _observe_spin(f: BatchedFields) -> dict[str, np.ndarray]:
    spinner = _xz(f.sensor("spinner"))
    position = np.concatenate([f.sensor("proximal"), f.sensor("distal"), _xz(f.sensor("tip")) - spinner], axis=1)
    velocity = np.concatenate(
        [f.sensor("proximal_velocity"), f.sensor("distal_velocity"), f.sensor("hinge_velocity")], axis=1
    )
    touch = np.log1p(np.concatenate([f.sensor("touchtop"), f.sensor("touchbottom")], axis=1))
    return {"position": position, "velocity": velocity, "touch": touch}


def _observe_turn(f: BatchedFields) -> dict[str, np.ndarray]:
    obs = _observe_spin(f)
    spinner = _xz(f.sensor("spinner"))
    target = _xz(f.sensor("target")) - spinner
    tip = obs["position"][:, 2:4]
    # The task resizes the target each episode: read the radius from the live model.
    radius = f.model.site_size[mujoco.mj_name2id(f.model, mujoco.mjtObj.mjOBJ_SITE, "target"), 0]
    obs["target_position"] = target
    obs["dist_to_target"] = np.linalg.norm(target - tip, axis=1, keepdims=True) - radius
    return obs


register_observer("finger", "spin", fields=("sensordata",))(_observe_spin)
register_observer("finger", "turn_easy", "turn_hard", fields=("sensordata",))(_observe_turn)
