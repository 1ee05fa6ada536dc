"""Observations computed from batched MuJoCo arrays, for planning with the true simulator.

A planner steps many copies of a task's physics at once (``mujoco.batch``) and needs their
observations without a Python loop over copies. Each domain registers an observer: a function
from ``BatchedFields`` (named access to ``[B, ...]`` arrays such as ``qpos`` or ``xmat``) to
the observation entries, written to reproduce dm_control's ``get_observation`` exactly (tests
compare it with the environment's observations).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass

import mujoco
import numpy as np

from mbrl_gym.envs.layout import ObservationLayout

# Row-major entries of a 3x3 rotation matrix, as dm_control names them.
XX, XY, XZ, YX, YY, YZ, ZX, ZY, ZZ = range(9)


class BatchedFields:
    """Named access to batched MjData arrays ``[B, ...]`` of one model.

    Args:
        model: the MjModel, for names and constants (a task may change constants per episode,
            so pass the live model).
        arrays: field name -> ``[B, ...]`` array (``qpos``, ``qvel``, ``xpos``, ``xmat``, ...).
    """

    def __init__(self, model: mujoco.MjModel, arrays: Mapping[str, np.ndarray]):
        self.model = model
        self.arrays = arrays

    def __getitem__(self, field: str) -> np.ndarray:
        return self.arrays[field]

    def _id(self, kind: mujoco.mjtObj, name: str) -> int:
        index = mujoco.mj_name2id(self.model, kind, name)
        if index < 0:
            raise KeyError(f"model has no {kind.name[6:].lower()} named {name!r}")
        return index

    def body(self, field: str, name: str) -> np.ndarray:
        """``field`` (``xpos`` or ``xmat``) of body ``name``: ``[B, 3]`` or ``[B, 9]``."""
        return self.arrays[field][:, self._id(mujoco.mjtObj.mjOBJ_BODY, name)]

    def geom(self, field: str, name: str) -> np.ndarray:
        return self.arrays[field][:, self._id(mujoco.mjtObj.mjOBJ_GEOM, name)]

    def sensor(self, name: str) -> np.ndarray:
        """Sensor ``name``'s values, ``[B, dim]``."""
        index = self._id(mujoco.mjtObj.mjOBJ_SENSOR, name)
        start = self.model.sensor_adr[index]
        return self.arrays["sensordata"][:, start : start + self.model.sensor_dim[index]]

    @classmethod
    def from_data(cls, model: mujoco.MjModel, data: mujoco.MjData, fields: tuple[str, ...]) -> BatchedFields:
        """A batch of one from a live MjData (copies)."""
        return cls(model, {f: np.array(getattr(data, f))[None] for f in fields})


ObserveFn = Callable[[BatchedFields], Mapping[str, np.ndarray]]


@dataclass(frozen=True)
class Observer:
    """A domain's observation function and the MjData fields it reads."""

    fn: ObserveFn
    fields: tuple[str, ...]

    def __call__(self, fields: BatchedFields, layout: ObservationLayout, out: np.ndarray | None = None) -> np.ndarray:
        """Flat observations ``[B, obs_dim]`` in ``layout`` order, written into ``out`` if given."""
        entries = self.fn(fields)
        batch = next(iter(fields.arrays.values())).shape[0]
        out = np.empty((batch, layout.dim)) if out is None else out
        for key, sl in layout.items():
            out[:, sl] = np.reshape(entries[key], (batch, -1))
        return out


_OBSERVERS: dict[tuple[str, str], Observer] = {}


def register_observer(domain: str, *tasks: str, fields: tuple[str, ...]) -> Callable[[ObserveFn], ObserveFn]:
    """Decorator: ``fn`` computes the observations of ``domain``'s ``tasks`` from ``fields``."""

    def decorate(fn: ObserveFn) -> ObserveFn:
        for task in tasks:
            _OBSERVERS[(domain, task)] = Observer(fn, fields)
        return fn

    return decorate


def observer_for(domain: str, task: str) -> Observer | None:
    """The registered observer of a task, or None."""
    from mbrl_gym.envs import tasks  # noqa: F401  (importing registers every domain)

    return _OBSERVERS.get((domain, task))
