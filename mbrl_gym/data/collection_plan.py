"""What a ``CollectConfig`` resolves to on its environment: timing, the snapshot timesteps, the device.

Everything here is checked before a collection creates its folder, so a refused config leaves nothing.
"""

from __future__ import annotations

import inspect
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, cast

import gymnasium as gym

from mbrl_gym.common.device import resolve_device
from mbrl_gym.data.agents import algorithm_class, is_off_policy
from mbrl_gym.data.config import CollectConfig
from mbrl_gym.data.schedule import check_snapshot_steps, snapshot_schedule
from mbrl_gym.envs.task_spec import env_id as make_env_id

if TYPE_CHECKING:
    from mbrl_gym.envs.dmc_env import DMCEnv

# Arguments of an algorithm's constructor that collection sets itself, so hyperparams may not.
_SET_BY_COLLECTION = {"self", "policy", "env", "seed", "device", "tensorboard_log", "verbose", "_init_setup_model"}


@dataclass(frozen=True)
class CollectionPlan:
    """What a config resolves to on its environment.

    Attributes:
        env_id, env_kwargs: ``gym.make`` arguments.
        episode_steps: control steps per episode.
        control_dt, physics_dt: seconds per control step and per physics step.
        granularity: timesteps (control steps) between points where a snapshot can fall.
        total_timesteps: the training budget in control steps after rounding to ``granularity``.
        snapshot_steps: the snapshots' timesteps (control steps).
        device: the agent's torch device, resolved (``"cpu"``, ``"cuda"``, ``"cuda:1"``).
        action_repeat: control steps per agent decision.
        snapshot_decisions: the agent's decisions (SB3's ``num_timesteps``) at each snapshot; equal to
            ``snapshot_steps`` where ``action_repeat`` is 1.
    """

    env_id: str
    env_kwargs: dict[str, Any]
    episode_steps: int
    control_dt: float
    physics_dt: float
    granularity: int
    total_timesteps: int
    snapshot_steps: tuple[int, ...]
    device: str = "cpu"
    action_repeat: int = 1
    snapshot_decisions: tuple[int, ...] = ()

    @property
    def total_decisions(self) -> int:
        """The agent's decisions over the whole training run (SB3's ``total_timesteps``)."""
        return self.snapshot_decisions[-1] if self.snapshot_decisions else self.total_timesteps

    def make_env(self) -> gym.Env:
        """A new environment of the collection's task, as ``gym.make`` builds it from the plan."""
        return gym.make(self.env_id, **self.env_kwargs)


def plan_collection(config: CollectConfig) -> CollectionPlan:
    """Resolve a config: the env's timing, the snapshot timesteps, the device (clear errors where they do not fit)."""
    plan, env = resolve_collection(config)
    env.close()
    return plan


def resolve_collection(config: CollectConfig) -> tuple[CollectionPlan, gym.Env]:
    """``plan_collection``'s plan and the environment it was read from, left open for the caller to use and close.

    Raises:
        ValueError: an unknown hyperparameter or device, a control step or time limit the task refuses, a
            task without a time limit, or snapshots that do not fit the training timesteps.
    """
    _check_hyperparams(config)
    device = str(resolve_device(config.device, "CollectConfig.device"))
    env_id = make_env_id(*config.task.split("-", 1))
    kwargs = config.env_kwargs()
    env = gym.make(env_id, **kwargs)  # ValueError for a bad control step or time limit
    try:
        base = cast("DMCEnv", env.unwrapped)
        if base.max_episode_steps is None:
            raise ValueError(f"{config.task} has no time limit; give time_limit_s so episodes end")
        episode_steps = int(base.max_episode_steps)
        granularity, total, steps = _snapshot_steps(config, episode_steps)
        decisions = [decisions_at(s, episode_steps, config.action_repeat) for s in steps]
        plan = CollectionPlan(
            env_id=env_id,
            env_kwargs=kwargs,
            episode_steps=episode_steps,
            control_dt=float(base.control_dt),
            physics_dt=float(base.physics_dt),
            granularity=int(granularity),
            total_timesteps=int(total),
            snapshot_steps=tuple(int(s) for s in steps),
            device=device,
            action_repeat=config.action_repeat,
            snapshot_decisions=tuple(decisions),
        )
    except BaseException:
        env.close()
        raise
    return plan, env


def decisions_at(timestep: int, episode_steps: int, action_repeat: int) -> int:
    """The agent's decisions in ``timestep`` control steps of whole episodes (or of whole repeats).

    An episode of ``T`` control steps takes ``ceil(T / action_repeat)`` decisions: where the repeat
    does not divide ``T``, the episode's last decision is cut short by the time limit.
    """
    episodes, rest = divmod(int(timestep), episode_steps)
    return episodes * -(-episode_steps // action_repeat) + -(-rest // action_repeat)


def _snapshot_steps(config: CollectConfig, episode_steps: int) -> tuple[int, int, list[int]]:
    """``(granularity, total timesteps, snapshot timesteps)``: snapshots fall where training can pause."""
    repeat = config.action_repeat
    if is_off_policy(config.algo):
        # Snapshots (and the checkpoints training resumes from) fall between whole training episodes.
        granularity, unit = episode_steps * config.n_envs, f"one training episode ({episode_steps} steps)"
    else:
        if episode_steps % repeat:
            raise ValueError(
                f"action_repeat={repeat} does not divide the {episode_steps}-step episodes, so {config.algo.upper()}'s "
                "rollouts would not fall on whole control steps; choose a divisor or an off-policy algorithm"
            )
        n_steps = int(config.hyperparams.get("n_steps", _default_arg(config.algo, "n_steps")))
        granularity, unit = n_steps * config.n_envs * repeat, f"one rollout ({n_steps} steps)"
        if repeat > 1:
            unit = f"one rollout ({n_steps} decisions of {repeat} steps)"
    if config.n_envs > 1:
        unit += f" x {config.n_envs} envs"
    if config.snapshot_steps is not None:
        steps = check_snapshot_steps(config.snapshot_steps, granularity)
        return granularity, steps[-1], steps
    total = (config.total_timesteps // granularity) * granularity
    if total == 0:
        raise ValueError(
            f"total_timesteps={config.total_timesteps} is shorter than {unit}, the least training between snapshots"
        )
    try:
        steps = snapshot_schedule(total, config.n_snapshots, config.first_snapshot, granularity)
    except ValueError as error:
        raise ValueError(f"{error} (snapshots fall every {unit})") from None
    return granularity, total, steps


def _check_hyperparams(config: CollectConfig) -> None:
    cls = algorithm_class(config.algo)
    known = set(inspect.signature(cls.__init__).parameters) - _SET_BY_COLLECTION
    unknown = sorted(set(config.hyperparams) - known)
    if unknown:
        raise ValueError(f"{cls.__name__} has no hyperparameter(s) {unknown}; it takes {sorted(known)}")


def _default_arg(algo: str, name: str) -> Any:
    return inspect.signature(algorithm_class(algo).__init__).parameters[name].default
