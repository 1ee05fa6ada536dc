"""What the rest of mbrl_gym knows about a dm_control task without holding an environment."""

from __future__ import annotations

import difflib
import functools
import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
from dm_control import suite
from dm_control.rl import control

from mbrl_gym._gl import allow_headless
from mbrl_gym.common.timesteps import multiple_of
from mbrl_gym.envs.angles import angle_dims, cosine_sine_pairs
from mbrl_gym.envs.layout import ObservationLayout
from mbrl_gym.envs.limits import position_limits
from mbrl_gym.envs.rewards import RewardContext, TaskReward, reward_factory

NAMESPACE = "mbrl_gym"
ENV_VERSION = 0


def env_id(domain: str, task: str) -> str:
    """The Gymnasium id of a suite task, e.g. ``mbrl_gym/cartpole-swingup-v0``."""
    return f"{NAMESPACE}/{domain}-{task}-v{ENV_VERSION}"


def parse_task_name(name: str) -> tuple[str, str]:
    """``(domain, task)`` of a short name (``cartpole-swingup``) or a full id
    (``mbrl_gym/cartpole-swingup-v0``); unknown names raise ``ValueError`` with suggestions."""
    if not isinstance(name, str):
        raise TypeError(f"task name must be a string like 'cartpole-swingup', got {name!r}")
    short = name
    if short.startswith(NAMESPACE + "/"):
        short = short[len(NAMESPACE) + 1 :]
    if short.endswith(f"-v{ENV_VERSION}"):
        short = short[: -len(f"-v{ENV_VERSION}")]
    known = {f"{d}-{t}": (d, t) for d, t in suite.ALL_TASKS}
    if short in known:
        return known[short]
    close = difflib.get_close_matches(short, known, n=3)
    hint = f"; did you mean {', '.join(close)}?" if close else "; run `mbrl-gym envs` for the list"
    raise ValueError(f"unknown task {name!r} (expected '<domain>-<task>' of dm_control.suite){hint}")


def load_dm_env(
    domain: str, task: str, control_dt: float | None = None, seed: int | None = None
) -> tuple[control.Environment, float]:
    """Build a dm_control environment with the given control step; return it and its episode length (s).

    The suite's own loaders fix the control step for some domains (walker, finger), so the
    environment is rebuilt around the loader's physics and task with our control step. The
    episode length in seconds is kept; the returned environment has no time limit of its own
    (``DMCEnv`` counts steps itself, avoiding float step limits).
    """
    base = suite.load(domain, task, task_kwargs={"random": seed})
    allow_headless(base.physics)
    physics_dt = float(base.physics.timestep())
    default_dt = float(base.control_timestep())
    time_limit_s = float(base._step_limit) * default_dt
    if math.isfinite(time_limit_s):
        time_limit_s = round(time_limit_s, 9)
    dt = default_dt if control_dt is None else float(control_dt)
    check_control_dt(dt, physics_dt, f"{domain}-{task}")
    env = control.Environment(base.physics, base.task, time_limit=float("inf"), n_sub_steps=round(dt / physics_dt))
    return env, time_limit_s


def check_control_dt(control_dt: float, physics_dt: float, name: str) -> int:
    """Number of physics steps per control step; a clear error where it is not a whole number."""
    if not (isinstance(control_dt, (int, float)) and math.isfinite(control_dt) and control_dt > 0):
        raise ValueError(f"control_timestep must be a positive number of seconds, got {control_dt!r}")
    n = multiple_of(control_dt, physics_dt)
    if n is None:
        nearest = max(1, round(control_dt / physics_dt))
        raise ValueError(
            f"control_timestep={control_dt} s is not a whole multiple of {name}'s physics step "
            f"{physics_dt} s (try {nearest * physics_dt:g} s)"
        )
    return n


@dataclass(frozen=True, eq=False)
class TaskSpec:
    """A suite task's observation layout, action bounds, timing and batched reward.

    Attributes:
        domain, task: dm_control names, e.g. ``"cartpole"``, ``"swingup"``.
        layout: where each observation entry lies in the flat observation vector.
        action_low, action_high: action bounds, float32 arrays of shape ``[action_dim]``.
        physics_dt: MuJoCo time step, seconds.
        default_control_dt: dm_control's control step, seconds.
        time_limit_s: episode length in seconds (``inf`` for tasks without one).
        reward: the batched reward on (next observation, action), or None where the task has none.
        angle_dims: indices of the flat observation's raw angles of unlimited hinges (``envs.angles``), which
            learned models read as ``(cos, sin)``; ``()`` for most tasks.
        position_limits: ``(index, low, high)`` per flat-observation entry that is a limited joint's position,
            with the joint's range (``envs.limits``); ``ModelConfig.position_limits`` can clip predictions to it.
        unit_pairs: ``(i, j)`` per pair of flat-observation entries that are one angle's cosine and sine
            (``envs.angles.cosine_sine_pairs``); ``ModelConfig.unit_pairs`` can keep predictions on the unit circle.
    """

    domain: str
    task: str
    layout: ObservationLayout
    action_low: np.ndarray = field(repr=False)
    action_high: np.ndarray = field(repr=False)
    physics_dt: float
    default_control_dt: float
    time_limit_s: float
    reward: TaskReward | None = field(repr=False)
    angle_dims: tuple[int, ...] = ()
    position_limits: tuple[tuple[int, float, float], ...] = ()
    unit_pairs: tuple[tuple[int, int], ...] = ()

    @property
    def name(self) -> str:
        return f"{self.domain}-{self.task}"

    @property
    def env_id(self) -> str:
        return env_id(self.domain, self.task)

    @property
    def obs_dim(self) -> int:
        return self.layout.dim

    @property
    def action_dim(self) -> int:
        return int(self.action_low.shape[0])

    @property
    def has_batched_reward(self) -> bool:
        return self.reward is not None

    def reward_with(self, options: Mapping[str, float] | None) -> TaskReward | None:
        """The batched reward built with keyword ``options`` (``task_reward``); without options, this spec's own."""
        return task_reward(self.name, options) if options else self.reward

    def require_position_limits(self, setting: str) -> tuple[tuple[int, float, float], ...]:
        """``position_limits``, or a ``ValueError`` naming ``setting`` (what asked to clip) where there are none."""
        if not self.position_limits:
            raise ValueError(
                f"{setting}: {self.name} observes no limited joint's position to clip (cartpole's cart and "
                "reacher's wrist are such joints); leave it off"
            )
        return self.position_limits

    def require_unit_pairs(self, setting: str) -> tuple[tuple[int, int], ...]:
        """``unit_pairs``, or a ``ValueError`` naming ``setting`` (what asked to project) where there are none."""
        if not self.unit_pairs:
            raise ValueError(
                f"{setting}: {self.name} observes no angle as a (cosine, sine) pair to keep on the unit circle "
                "(cartpole's pole and the walker's orientations are such pairs); leave it off"
            )
        return self.unit_pairs

    def episode_steps(self, control_dt: float | None = None, time_limit_s: float | None = None) -> int | None:
        """Control steps per episode of ``time_limit_s`` (default dm_control's) at ``control_dt``
        (default dm_control's); None if unbounded."""
        limit = self.time_limit_s if time_limit_s is None else time_limit_s
        if not math.isfinite(limit):
            return None
        dt = self.default_control_dt if control_dt is None else control_dt
        return max(1, round(limit / dt))


def build_task_spec(domain: str, task: str, env: control.Environment, time_limit_s: float) -> TaskSpec:
    """The spec of an already built dm_control environment (its reward reads the model's constants)."""
    layout = ObservationLayout.from_spec(env.observation_spec())
    action_spec = env.action_spec()
    low = np.broadcast_to(np.asarray(action_spec.minimum, np.float32), action_spec.shape).copy()
    high = np.broadcast_to(np.asarray(action_spec.maximum, np.float32), action_spec.shape).copy()
    low.setflags(write=False)
    high.setflags(write=False)
    factory = reward_factory(domain, task)
    reward = None if factory is None else factory(_reward_context(domain, task, env, layout))
    return TaskSpec(
        domain=domain,
        task=task,
        layout=layout,
        action_low=low,
        action_high=high,
        physics_dt=float(env.physics.timestep()),
        default_control_dt=float(env.control_timestep()),
        time_limit_s=time_limit_s,
        reward=reward,
        angle_dims=angle_dims(domain, layout),
        position_limits=position_limits(env, layout),
        unit_pairs=cosine_sine_pairs(env, layout),
    )


def _reward_context(domain: str, task: str, env: control.Environment, layout: ObservationLayout) -> RewardContext:
    return RewardContext(domain, task, layout, int(env.action_spec().shape[0]), env.physics, env.task)


@functools.cache
def _cached_spec(domain: str, task: str) -> TaskSpec:
    env, time_limit_s = load_dm_env(domain, task)
    try:
        return build_task_spec(domain, task, env, time_limit_s)
    finally:
        env.close()


def get_task_spec(name: str) -> TaskSpec:
    """The ``TaskSpec`` of ``name`` (``cartpole-swingup`` or ``mbrl_gym/cartpole-swingup-v0``)."""
    return _cached_spec(*parse_task_name(name))


def task_reward(name: str, options: Mapping[str, float] | None = None) -> TaskReward:
    """The batched reward of task ``name``, built with the reward class's keyword ``options`` (its
    ``option_help`` lists them); without options, the spec's own (``get_task_spec(name).reward``).

    ``ValueError`` for a task without a batched reward or an option its reward does not take.
    """
    spec = get_task_spec(name)
    if spec.reward is None:
        raise ValueError(
            f"{spec.name} has no batched reward, so it cannot be planned with; `mbrl-gym envs` lists each task's "
            "batched_reward"
        )
    if not options:
        return spec.reward
    return _reward_with_options(spec.domain, spec.task, tuple(sorted(options.items())))


@functools.cache
def _reward_with_options(domain: str, task: str, options: tuple[tuple[str, float], ...]) -> TaskReward:
    factory = reward_factory(domain, task)
    assert factory is not None  # task_reward checked the spec's reward
    accepted: dict[str, str] = getattr(factory, "option_help", {})
    unknown = sorted(name for name, _ in options if name not in accepted)
    if unknown:
        takes = "; ".join(f"{k}: {v}" for k, v in accepted.items()) if accepted else "none"
        raise ValueError(f"{domain}-{task}'s reward takes no option(s) {unknown}; the options it takes: {takes}")
    env, _ = load_dm_env(domain, task)
    try:
        ctx = _reward_context(domain, task, env, ObservationLayout.from_spec(env.observation_spec()))
        reward = factory(ctx, **dict(options))
    finally:
        env.close()
    reward.options = dict(options)
    return reward
