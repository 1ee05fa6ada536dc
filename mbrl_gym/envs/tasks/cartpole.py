"""Cartpole: observation ``position`` = [cart x, (cos, sin) per pole], ``velocity`` = [cart, poles]."""

from __future__ import annotations

import numpy as np
from dm_control.suite import cartpole as dm_cartpole

from mbrl_gym.common.array_ops import Array, amin, tolerance
from mbrl_gym.envs.observers import BatchedFields, register_observer
from mbrl_gym.envs.rewards import RewardContext, TaskReward, register_reward


class CartpoleReward(TaskReward):
    """dm_control's cartpole reward (smooth or sparse), exact."""

    def __init__(self, ctx: RewardContext, sparse: bool):
        super().__init__(ctx.layout, ctx.action_dim)
        self.sparse = sparse
        self.cart_range = dm_cartpole.Balance._CART_RANGE
        self.angle_cosine_range = dm_cartpole.Balance._ANGLE_COSINE_RANGE
        self.description = (
            "cart centred and every pole upright (sparse indicator)"
            if sparse
            else "upright poles, centred cart, small control and pole velocities"
        )

    def compute(self, next_obs: Array, action: Array) -> Array:
        position = self.obs(next_obs, "position")
        cart = position[..., 0]
        pole_cosine = position[..., 1::2]
        if self.sparse:
            in_bounds = tolerance(cart, self.cart_range)
            return in_bounds * tolerance(pole_cosine, self.angle_cosine_range).prod(-1)
        angular_velocity = self.obs(next_obs, "velocity")[..., 1:]
        upright = ((pole_cosine + 1) / 2).mean(-1)
        centered = (1 + tolerance(cart, margin=2)) / 2
        small_control = (4 + tolerance(action[..., 0], margin=1, value_at_margin=0, sigmoid="quadratic")) / 5
        small_velocity = (1 + amin(tolerance(angular_velocity, margin=5))) / 2
        return upright * small_control * small_velocity * centered


@register_reward("cartpole", "swingup", "balance", "two_poles", "three_poles")
def _smooth(ctx: RewardContext) -> TaskReward:
    return CartpoleReward(ctx, sparse=False)


@register_reward("cartpole", "swingup_sparse", "balance_sparse")
def _sparse(ctx: RewardContext) -> TaskReward:
    return CartpoleReward(ctx, sparse=True)


@register_observer(
    "cartpole",
    "swingup",
    "balance",
    "two_poles",
    "three_poles",
    "swingup_sparse",
    "balance_sparse",
    fields=("qpos", "qvel"),
)
def observe(f: BatchedFields) -> dict[str, np.ndarray]:
    # dm_control reads each pole's (zz, xz) rotation entries. The poles hinge about +y, each on
    # the one before, so those are (cos, sin) of the summed hinge angles: computed from the
    # state alone, which cartpole's RK4 integrator needs (its derived fields are not current).
    angles = np.cumsum(f["qpos"][:, 1:], axis=1)
    poles = np.stack([np.cos(angles), np.sin(angles)], axis=2).reshape(len(angles), -1)
    return {"position": np.concatenate([f["qpos"][:, :1], poles], axis=1), "velocity": f["qvel"]}
