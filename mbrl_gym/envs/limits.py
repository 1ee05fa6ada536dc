"""Observation entries that are the positions of limited joints, and those joints' ranges.

Many suite tasks observe limited joints by their raw position: cartpole's cart (``position[0]``, the slider,
+-1.8 m), reacher's wrist (``position[1]``, +-160 degrees), finger's two joints, the swimmer's, hopper's,
humanoid's and quadruped's joint angles (the walker observes orientations instead: none). The joint cannot
pass its limit, but a network fitted on little data near the limit predicts it passing (a model of cartpole
trained on five episodes put the cart 0.4-0.6 m past its wall 0.25 s ahead), and a planner then plans through
the wall. ``TaskSpec.position_limits`` lists ``(observation index, low, high)``
for each; ``ModelConfig.position_limits`` clips a learned model's predictions of those entries to the range.

They are found from the simulator, not listed by hand: an entry is a joint's position when moving that joint
(and nothing else) to two places inside its range moves the entry by exactly as much both times, and no other
joint moves it. MuJoCo's limits are soft (cartpole's cart is observed up to ~0.2 m past its range), so the clip
is a bound on where the joint can go, not a model of the contact.
"""

from __future__ import annotations

from typing import Any

import mujoco
import numpy as np

from mbrl_gym.envs.layout import ObservationLayout

_ONE_DOF = (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE))


def position_limits(env: Any, layout: ObservationLayout) -> tuple[tuple[int, float, float], ...]:
    """``(index, low, high)`` per entry of the flat observation of ``layout`` that is the position of one limited
    hinge or slide joint of the dm_control environment ``env`` (its range in radians or metres), ascending.

    Reads ``env``'s current state and restores it."""
    physics, model = env.physics, env.physics.model

    def observe() -> np.ndarray:
        physics.forward()
        return layout.flatten(env.task.get_observation(physics))

    saved = physics.get_state().copy()
    try:
        before = observe()
        tracked: dict[int, list[int]] = {}  # observation index -> the joints it follows
        for joint in range(model.njnt):
            low, high = model.jnt_range[joint]
            if int(model.jnt_type[joint]) not in _ONE_DOF or not model.jnt_limited[joint] or not high > low:
                continue
            address = model.jnt_qposadr[joint]
            start = float(physics.data.qpos[address])
            follows = None
            for fraction in (0.4, 0.6):
                physics.data.qpos[address] = low + fraction * (high - low)
                moved = observe() - before
                delta = physics.data.qpos[address] - start
                physics.data.qpos[address] = start
                hits = set(np.flatnonzero(np.abs(moved - delta) < 1e-6 * max(1.0, abs(delta))).tolist())
                follows = hits if follows is None else follows & hits
            for index in follows or ():
                tracked.setdefault(index, []).append(joint)
        return tuple(
            (index, float(model.jnt_range[joints[0]][0]), float(model.jnt_range[joints[0]][1]))
            for index, joints in sorted(tracked.items())
            if len(joints) == 1
        )
    finally:
        physics.set_state(saved)
        physics.forward()
