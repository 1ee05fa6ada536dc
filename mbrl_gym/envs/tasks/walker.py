"""Walker: ``orientations`` = (xx, xz) of the 7 bodies' rotations, ``height`` = torso z,
``velocity`` = qvel [rootz, rootx, rooty, 6 joints]."""

from __future__ import annotations

import sys
from typing import Any

import numpy as np
from dm_control.suite import walker as dm_walker

from mbrl_gym.common.array_ops import Array, is_tensor, tolerance
from mbrl_gym.envs.observers import XX, XZ, BatchedFields, register_observer
from mbrl_gym.envs.rewards import RewardContext, TaskReward, register_reward


class PlanarCentreOfMassVelocity:
    """The horizontal velocity of a planar body tree's centre of mass, from its observation.

    dm_control rewards walking by ``torso_subtreelinvel``, the velocity of the whole walker's centre
    of mass, which the observation does not list; it is computable from what it does list. Every
    link turns about the world y axis, so a body's rotation is fixed by its (xx, xz) entries (cos
    and sin of its pitch). A body's joint anchor sits at its parent's origin plus the parent's
    rotation of (body offset + anchor offset), and the body's origin at the anchor less its own
    rotation of the anchor offset (MuJoCo turns a body about its joint's anchor). A centre of mass
    then moves with the root's x slide plus, for each hinge on its path from the root,
    ``qvel_j * axis_y_j * (c_z - anchor_z)`` (the x row of ``omega x r``).

    Args:
        model: the MuJoCo model (constants only: tree, offsets, masses, joints).
        slide_x_dof: the velocity index of the root's world-x slide joint.
    """

    def __init__(self, model: Any, slide_x_dof: int):
        self.slide_x_dof = slide_x_dof
        bodies = range(1, model.nbody)
        self.parent = {b: int(model.body_parentid[b]) for b in bodies}
        self.offset = {b: (float(model.body_pos[b, 0]), float(model.body_pos[b, 2])) for b in bodies}
        self.com_offset = {b: (float(model.body_ipos[b, 0]), float(model.body_ipos[b, 2])) for b in bodies}
        masses = {b: float(model.body_mass[b]) for b in bodies}
        self.mass_fraction = {b: masses[b] / sum(masses.values()) for b in bodies}
        if not np.allclose(model.body_quat[1:], [1.0, 0.0, 0.0, 0.0]):
            raise ValueError("bodies with a fixed rotation offset are not supported")
        self.hinge: dict[int, tuple[int, float, tuple[float, float]]] = {}  # body -> (dof, axis y, anchor)
        for j in range(model.njnt):
            if int(model.jnt_type[j]) != 3:  # mjJNT_HINGE
                continue
            body, axis = int(model.jnt_bodyid[j]), model.jnt_axis[j]
            if abs(axis[0]) > 1e-12 or abs(axis[2]) > 1e-12 or body in self.hinge:
                raise ValueError(f"joint {j}: one hinge about the y axis per body is what a planar tree has")
            anchor = (float(model.jnt_pos[j, 0]), float(model.jnt_pos[j, 2]))
            self.hinge[body] = (int(model.jnt_dofadr[j]), float(axis[1]), anchor)
        self.subtree = {b: [c for c in bodies if self._descends(c, b)] for b in bodies}
        # Positions are linear in the (cos, sin) entries, so each lever is an affine map of the
        # orientations: found once by evaluating ``levers`` at zero and at each unit vector, then
        # applied as one matrix product (ten times faster than the tree walk on planner batches).
        basis = np.vstack([np.zeros(2 * len(self.parent)), np.eye(2 * len(self.parent))])
        at_basis = self.levers(basis)
        self._lever_offset = at_basis[0]
        self._lever_slope = at_basis[1:] - at_basis[0]  # [2 * n_bodies, n_hinges]
        self._hinge_dofs = [dof for dof, _, _ in self.hinge.values()]
        self._hinge_axes = np.array([axis_y for _, axis_y, _ in self.hinge.values()])
        self._torch_coefficients: dict[Any, tuple[Any, Any, Any]] = {}

    def _descends(self, body: int, ancestor: int) -> bool:
        while body != 0:
            if body == ancestor:
                return True
            body = self.parent[body]
        return False

    def __call__(self, orientations: Array, qvel: Array) -> Array:
        """``[...]`` x velocity (m/s) from ``orientations [..., 2 * n_bodies]`` and ``qvel [..., n_dof]``."""
        if is_tensor(orientations):
            key = (orientations.dtype, orientations.device)
            if key not in self._torch_coefficients:
                torch = sys.modules["torch"]
                self._torch_coefficients[key] = tuple(
                    torch.as_tensor(a, dtype=orientations.dtype, device=orientations.device)
                    for a in (self._lever_slope, self._lever_offset, self._hinge_axes)
                )
            slope, offset, axes = self._torch_coefficients[key]
        else:
            slope, offset, axes = self._lever_slope, self._lever_offset, self._hinge_axes
        levers = orientations @ slope + offset  # [..., n_hinges]
        return qvel[..., self.slide_x_dof] + (qvel[..., self._hinge_dofs] * axes * levers).sum(-1)

    def levers(self, orientations: Array) -> Array:
        """``[..., n_hinges]``: per hinge, the mass-weighted mean height of the centres of mass it moves
        above its anchor (m), which times the hinge's velocity is its share of the x velocity."""
        cos = {b: orientations[..., 2 * (b - 1)] for b in self.parent}
        sin = {b: orientations[..., 2 * (b - 1) + 1] for b in self.parent}

        def turn(b: int, local: tuple[Any, Any]) -> tuple[Any, Any]:
            """``local`` (x, z) in body b's frame, in world axes."""
            return cos[b] * local[0] + sin[b] * local[1], cos[b] * local[1] - sin[b] * local[0]

        origin: dict[int, tuple[Any, Any]] = {}
        anchor: dict[int, tuple[Any, Any]] = {}
        for b in self.parent:  # MuJoCo orders parents before children
            hinge_offset = self.hinge[b][2] if b in self.hinge else (0.0, 0.0)
            if self.parent[b] == 0:
                # The root: positions relative to its pre-joint frame are all the sum needs.
                at: tuple[Any, Any] = hinge_offset
            else:
                parent = self.parent[b]
                dx, dz = turn(parent, (self.offset[b][0] + hinge_offset[0], self.offset[b][1] + hinge_offset[1]))
                at = (origin[parent][0] + dx, origin[parent][1] + dz)
            back_x, back_z = turn(b, hinge_offset)
            anchor[b], origin[b] = at, (at[0] - back_x, at[1] - back_z)
        com_z = {b: origin[b][1] + turn(b, self.com_offset[b])[1] for b in self.parent}
        levers = [
            sum(self.mass_fraction[c] * (com_z[c] - anchor[body][1]) for c in self.subtree[body]) for body in self.hinge
        ]
        return np.stack(levers, axis=-1)


class WalkerReward(TaskReward):
    """dm_control's walker reward on observations, exact for stand, walk and run.

    Standing (torso height and uprightness) reads the observation directly: the walker is planar,
    so the torso's ``zz`` rotation entry equals its ``xx`` entry, the first orientation. Walking and
    running reward the horizontal velocity of the whole-body centre of mass, which
    ``PlanarCentreOfMassVelocity`` reconstructs from the orientations and joint velocities.
    """

    kind = "exact"

    def __init__(self, ctx: RewardContext):
        super().__init__(ctx.layout, ctx.action_dim)
        self.move_speed = float(ctx.dm_task._move_speed)
        self.stand_height = dm_walker._STAND_HEIGHT
        rootx = ctx.physics.model.name2id("rootx", "joint")
        self.centre_of_mass_velocity = PlanarCentreOfMassVelocity(
            ctx.physics.model, int(ctx.physics.model.jnt_dofadr[rootx])
        )
        self.description = (
            "torso height and uprightness"
            if self.move_speed == 0
            else f"stand x centre-of-mass forward speed >= {self.move_speed} m/s"
        )

    def compute(self, next_obs: Array, action: Array) -> Array:
        if self.move_speed == 0:
            return self.reward_given_velocity(next_obs, None)
        velocity = self.centre_of_mass_velocity(self.obs(next_obs, "orientations"), self.obs(next_obs, "velocity"))
        return self.reward_given_velocity(next_obs, velocity)

    def reward_given_velocity(self, next_obs: Array, horizontal_velocity: Array | None) -> Array:
        """The reward with the centre of mass's forward velocity (m/s) supplied (unused for stand)."""
        height = self.obs(next_obs, "height")[..., 0]
        torso_upright = self.obs(next_obs, "orientations")[..., 0]
        standing = tolerance(height, bounds=(self.stand_height, float("inf")), margin=self.stand_height / 2)
        stand_reward = (3 * standing + (1 + torso_upright) / 2) / 4
        if self.move_speed == 0 or horizontal_velocity is None:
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
