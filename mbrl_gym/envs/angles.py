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
