"""Observation entries that are the positions of limited joints, and those joints' ranges.

A few suite tasks observe a limited joint by its raw position: cartpole's cart (``position[0]``, the slider,
limited to +-1.8 m) and reacher's wrist (``position[1]``, +-160 degrees). The joint cannot pass its limit, but a
network fitted on little data near the limit predicts it passing (a model of cartpole trained on five episodes
put the cart 0.4-0.6 m beyond the wall 0.25 s ahead), and a planner then plans through the wall.
``TaskSpec.position_limits`` lists ``(observation index, low, high)`` for each, the range read from the MuJoCo
model; ``ModelConfig.position_limits`` clips a learned model's predictions of those entries to their range.
MuJoCo's limits are soft (cartpole's cart is observed up to ~0.2 m past its range), so the clip is a bound on
where the joint can go, not an exact model of the contact. tests/envs/test_limits.py checks each entry against
the simulator (moving the joint moves exactly that observation element, by the same amount).
"""

from __future__ import annotations

from typing import Any

from mbrl_gym.envs.layout import ObservationLayout

# domain -> {observation entry: {element: limited joint's name}}, the same for each of the domain's tasks.
LIMITED_POSITIONS: dict[str, dict[str, dict[int, str]]] = {
    "cartpole": {"position": {0: "slider"}},
    "reacher": {"position": {1: "wrist"}},
}


def position_limits(domain: str, layout: ObservationLayout, physics: Any) -> tuple[tuple[int, float, float], ...]:
    """``(index, low, high)`` per observed limited-joint position of ``domain`` (``LIMITED_POSITIONS``), the index
    in the flat observation of ``layout`` and the range from ``physics``'s model (metres or radians)."""
    limits: list[tuple[int, float, float]] = []
    for key, elements in LIMITED_POSITIONS.get(domain, {}).items():
        entry = layout[key]
        for element, joint in elements.items():
            if element >= entry.stop - entry.start:
                raise ValueError(
                    f"{domain}: limited-position element {element} of observation entry {key!r} is out of range "
                    f"(the entry has {entry.stop - entry.start} elements)"
                )
            if not physics.named.model.jnt_limited[joint]:
                raise ValueError(f"{domain}: joint {joint!r} is declared limited but its MJCF sets no range")
            low, high = (float(v) for v in physics.named.model.jnt_range[joint])
            limits.append((entry.start + element, low, high))
    return tuple(sorted(limits))
