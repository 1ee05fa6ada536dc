"""Observation entries that are raw angles of unlimited hinges.

dm_control observes a few joints by their raw position: reacher's shoulder, for one, turns freely, so its
``position[0]`` grows without bound as the arm spins (``-29 rad`` after a few turns). The same pose then has
infinitely many observations, and a network trained on some turns meets the others as inputs outside its data.
``TaskSpec.angle_dims`` lists such entries' indices in the flat observation, and learned models read them as
``(cos, sin)`` (``ModelConfig.angle_dims``). Entries observed as cosines and sines already (cartpole's pole, the
pendulum, the walker's orientations) and joints with limits are not raw angles. tests/envs/test_angles.py finds
them in every suite task by turning each unlimited hinge a full turn and checks this table against it.
"""

from __future__ import annotations

from typing import Any

import mujoco
import numpy as np

from mbrl_gym.envs.layout import ObservationLayout

# domain -> {observation entry: indices within it}, the same for each of the domain's tasks.
UNLIMITED_ANGLES: dict[str, dict[str, tuple[int, ...]]] = {
    "cheetah": {"position": (1,)},  # the torso's pitch (rooty); position is qpos[1:]
    "fish": {"joint_angles": tuple(range(7))},  # tail and fin hinges
    "hopper": {"position": (1,)},  # the torso's pitch (rooty)
    "reacher": {"position": (0,)},  # the shoulder; the wrist is limited to +-160 degrees
}


def angle_dims(domain: str, layout: ObservationLayout) -> tuple[int, ...]:
    """Indices in the flat observation of ``layout`` that are raw unlimited-hinge angles, ascending (``()``: none)."""
    dims: list[int] = []
    for key, elements in UNLIMITED_ANGLES.get(domain, {}).items():
        entry = layout[key]
        if max(elements) >= entry.stop - entry.start:
            raise ValueError(
                f"{domain}: angle element {max(elements)} of observation entry {key!r} is out of range "
                f"(the entry has {entry.stop - entry.start} elements)"
            )
        dims.extend(entry.start + i for i in elements)
    return tuple(sorted(dims))


def cosine_sine_pairs(env: Any, layout: ObservationLayout, n_states: int = 8) -> tuple[tuple[int, int], ...]:
    """``(i, j)`` per pair of entries of one observation key of ``layout`` that are an angle's cosine and sine
    (cartpole's pole, the pendulum, the walker's and acrobot's body orientations), ascending; ``()``: none.

    Found from the simulator of the dm_control environment ``env``, not listed by hand: a pair qualifies when its
    squares sum to 1 in each of ``n_states`` random poses (every hinge at a random angle inside its range) and both
    entries vary between them. Reads ``env``'s current state and restores it."""
    physics, model = env.physics, env.physics.model
    hinges = [j for j in range(model.njnt) if int(model.jnt_type[j]) == int(mujoco.mjtJoint.mjJNT_HINGE)]
    rng = np.random.default_rng(0)
    saved = physics.get_state().copy()
    try:
        samples = []
        for _ in range(n_states):
            for joint in hinges:
                low, high = model.jnt_range[joint] if model.jnt_limited[joint] else (-np.pi, np.pi)
                physics.data.qpos[model.jnt_qposadr[joint]] = rng.uniform(low, high)
            physics.forward()
            samples.append(layout.flatten(env.task.get_observation(physics)))
    finally:
        physics.set_state(saved)
        physics.forward()
    obs = np.stack(samples)
    varies = obs.std(0) > 1e-3
    pairs: list[tuple[int, int]] = []
    taken: set[int] = set()
    for key in layout:
        entry = layout[key]
        for i in range(entry.start, entry.stop):
            for j in range(i + 1, entry.stop):
                if {i, j} & taken or not (varies[i] and varies[j]):
                    continue
                if np.allclose(obs[:, i] ** 2 + obs[:, j] ** 2, 1.0, atol=1e-6):
                    pairs.append((i, j))
                    taken.update((i, j))
    return tuple(pairs)
