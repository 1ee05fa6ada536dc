"""Batched rewards r_t = f(x_{t+1}, u_t) on flat observations, one class per domain.

A reward is written once, against ``mbrl_gym.common.array_ops.namespace``, and evaluates on
NumPy arrays (the environment) and on torch tensors (the planner) of shape ``[..., obs_dim]`` and
``[..., action_dim]``, returning ``[...]`` values in [0, 1].

Domains register a factory per task with ``register_reward``; the factory receives a
``RewardContext`` (layout, action size and the dm_control physics, to read model constants
such as target sizes) and returns a ``TaskReward``. A reward class may take keyword options (a
planning objective other than dm_control's threshold, say); it lists them in ``option_help``, and
``envs.task_spec.task_reward`` builds it with them, refusing names it does not list.
"""

from __future__ import annotations

import abc
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar, Literal

import numpy as np

from mbrl_gym.common.array_ops import Array, clip, is_tensor
from mbrl_gym.envs.layout import ObservationLayout

# How a batched reward relates to dm_control's (``TaskReward.kind``). "Dense" names only the env's
# choice of reward (``DMCEnv(reward="dense")``, the batched one), never a kind.
RewardFidelity = Literal["exact", "surrogate", "approx"]


@dataclass(frozen=True)
class RewardContext:
    """What a reward factory may read to build a task's reward."""

    domain: str
    task: str
    layout: ObservationLayout
    action_dim: int
    physics: Any  # dm_control Physics; read model constants only, never state.
    dm_task: Any  # the dm_control Task instance, for per-task constants (speeds, target sizes).


class TaskReward(abc.ABC):
    """A reward on (next observation, action), batched over leading axes.

    Attributes:
        kind: how the value relates to dm_control's reward. ``"exact"`` where it equals dm_control's
            reward for the same step (to float rounding); ``"surrogate"`` for a smooth stand-in for
            a sparse dm_control reward (1 where dm_control's is 1, falling with the distance to that
            goal); ``"approx"`` where
            dm_control uses a quantity the observation lacks and a stand-in from the observation
            replaces it.
        description: one line on what is rewarded and how it differs from dm_control's reward.
        option_help: the keyword options the class takes, each with its meaning and unit (empty: none).
        options: the options this instance was built with (empty: the defaults).
    """

    kind: RewardFidelity = "exact"
    description: str = ""
    option_help: ClassVar[dict[str, str]] = {}

    def __init__(self, layout: ObservationLayout, action_dim: int):
        self.layout = layout
        self.obs_dim = layout.dim
        self.action_dim = action_dim
        self.options: dict[str, float] = {}

    @abc.abstractmethod
    def compute(self, next_obs: Array, action: Array) -> Array:
        """The formula; inputs are already checked."""

    def __call__(self, next_obs: Array, action: Array) -> Array:
        """Reward of reaching ``next_obs`` [..., obs_dim] after ``action`` [..., action_dim]."""
        if next_obs.shape[-1:] != (self.obs_dim,):
            raise ValueError(
                f"reward expects observations with last dimension {self.obs_dim}, got shape {tuple(next_obs.shape)}"
            )
        if action.shape[-1:] != (self.action_dim,):
            raise ValueError(
                f"reward expects actions with last dimension {self.action_dim}, got shape {tuple(action.shape)}"
            )
        if is_tensor(next_obs) != is_tensor(action):
            # Mixed inputs are a caller bug that would silently copy on every call.
            raise TypeError("reward got one NumPy array and one torch tensor; pass both of one kind")
        if not is_tensor(next_obs):
            next_obs = np.asarray(next_obs, dtype=np.float64)
            action = np.asarray(action, dtype=np.float64)
        # Predicted observations can leave the physical manifold (a cosine of 1.2); clipping keeps
        # every reward in [0, 1] there and changes nothing on real observations.
        return clip(self.compute(next_obs, action), 0.0, 1.0)

    def obs(self, next_obs: Array, key: str) -> Array:
        """The entry ``key`` of a batch of flat observations."""
        return next_obs[..., self.layout[key]]

    def __repr__(self) -> str:
        options = "".join(f", {name}={value:g}" for name, value in sorted(self.options.items()))
        return f"{type(self).__name__}({self.kind}: {self.description}{options})"


def parse_reward_option(text: str) -> tuple[str, float]:
    """``"NAME=NUMBER"`` (as ``--reward-option`` takes it) as ``(name, number)``.

    Only the form is checked here; whether the task's reward takes ``name`` is ``task_reward``'s to say.

    Raises:
        ValueError: ``text`` is not a name, ``=`` and a number.
    """
    name, sep, value = text.partition("=")
    try:
        number = float(value) if sep and name.strip() else None
    except ValueError:
        number = None
    if number is None or not math.isfinite(number):
        raise ValueError(
            f"expected NAME=NUMBER (e.g. spin_velocity=20), got {text!r}; `mbrl-gym envs` lists each reward's options"
        )
    return name.strip(), number


# Called as factory(ctx, **options); a factory that takes options says which in an ``option_help`` dict.
RewardFactory = Callable[..., TaskReward]
_FACTORIES: dict[tuple[str, str], RewardFactory] = {}


def register_reward(domain: str, *tasks: str) -> Callable[[RewardFactory], RewardFactory]:
    """Decorator: register ``factory`` as the batched reward of ``domain``'s ``tasks``."""

    def decorate(factory: RewardFactory) -> RewardFactory:
        for task in tasks:
            _FACTORIES[(domain, task)] = factory
        return factory

    return decorate


def reward_factory(domain: str, task: str) -> RewardFactory | None:
    """The registered factory of a task, or None where the task has no batched reward."""
    from mbrl_gym.envs import tasks  # noqa: F401  (importing registers every domain's rewards)

    return _FACTORIES.get((domain, task))
