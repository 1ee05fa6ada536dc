"""Model-predictive control as a policy with Stable-Baselines3's ``predict()`` API."""

from __future__ import annotations

import math
import time
import warnings
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from mbrl_gym.common.timesteps import multiple_of
from mbrl_gym.planning.cem import CEMPlanner, TerminalValue
from mbrl_gym.planning.config import PlannerConfig
from mbrl_gym.planning.dynamics import Dynamics


@dataclass
class StepDiagnostics:
    """What the planner expected for one executed control step, and what then happened.

    Attributes:
        predicted_reward: the plan's predicted reward for the dynamics step covering this control step.
        predicted_return: the plan's predicted return over its horizon (at the last replan).
        observed_reward: the task's reward of the transition that followed (known one step later).
        planning_time_s: wall time of the replan (0 on steps that execute the existing plan).
        replanned: whether this step replanned.
        n_valid: non-diverged sequences at the last replan.
    """

    predicted_reward: float
    predicted_return: float
    planning_time_s: float
    replanned: bool
    n_valid: int
    observed_reward: float | None = None

    @property
    def reward_discrepancy(self) -> float | None:
        """Predicted minus observed reward (positive: the planner was optimistic; the paper's Fig. 6)."""
        return None if self.observed_reward is None else self.predicted_reward - self.observed_reward


@dataclass
class _EnvPlan:
    """Per-environment planning state: the current plan and how far into it we are."""

    points: torch.Tensor | None = None
    predicted_rewards: torch.Tensor | None = None
    predicted_return: float = 0.0
    n_valid: int = 0
    steps_since_replan: int = 0
    last_action: np.ndarray | None = None
    history: deque[StepDiagnostics] = field(default_factory=lambda: deque(maxlen=HISTORY_LIMIT))


# Diagnostics kept per environment: the current episode, at most this many steps (the longest suite
# episode at a 0.01 s step is 2500), so a loop that never passes episode_start stays bounded in memory.
HISTORY_LIMIT = 10_000


class MPCPolicy:
    """CEM-MPC over a ``Dynamics``, usable wherever SB3 expects a policy.

    ``predict`` takes one observation ``[obs_dim]`` or a batch ``[n_envs, obs_dim]`` (as SB3's
    ``evaluate_policy`` passes from a ``DummyVecEnv``) and keeps one warm-started plan per
    environment, reset where ``episode_start`` is true. It replans every ``replan_interval_s``
    and executes the current plan (interpolated at the control step) in between. A policy over
    the simulator is bound to its environments and takes exactly one observation per environment;
    one over a learned model takes any batch size (a plan per row, created on first use).

    Per-step diagnostics (``diagnostics``) cover the current episode, capped at the last
    ``HISTORY_LIMIT`` steps, so a loop that never signals an episode start does not grow them.

    Args:
        dynamics: one dynamics for all environments (a learned model), or one per environment
            (the simulator, which is bound to the environment it copies).
        config: planner settings.
        control_dt: the environments' control step, seconds.
        terminal_value: optional value of the last predicted observation, added to returns.
        seed: seeds the planner's sampling; the same seed gives the same actions.
        tensorboard_log: directory for per-step diagnostics as TensorBoard scalars.
        env: the environment(s) the policy acts in, for SB3 callbacks that ask for it (``get_env``);
            see ``bind_env``. None: unbound (``true_model_policy`` binds the envs it plans with).
    """

    def __init__(
        self,
        dynamics: Dynamics | Sequence[Dynamics],
        config: PlannerConfig,
        control_dt: float,
        terminal_value: TerminalValue | None = None,
        seed: int | None = 0,
        tensorboard_log: str | None = None,
        env: Any = None,
    ):
        self.dynamics: list[Dynamics] = [dynamics] if isinstance(dynamics, Dynamics) else list(dynamics)
        if not self.dynamics:
            raise ValueError("MPCPolicy needs at least one dynamics")
        first = self.dynamics[0]
        self.config = config
        if isinstance(control_dt, bool) or not isinstance(control_dt, (int, float)) or not control_dt > 0:
            raise ValueError(f"control_dt must be a positive number of seconds, got {control_dt!r}")
        if not math.isfinite(control_dt):
            raise ValueError(f"control_dt must be a finite number of seconds, got {control_dt!r}")
        self.control_dt = float(control_dt)
        replan_s = self.control_dt if config.replan_interval_s is None else config.replan_interval_s
        replan_every = multiple_of(replan_s, self.control_dt)
        if replan_every is None:
            raise ValueError(
                f"replan_interval_s={replan_s} is not a whole number of control steps of {self.control_dt} s"
            )
        self.replan_every = replan_every
        self.obs_dim, self.action_dim = first.obs_dim, first.action_dim
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (self.obs_dim,), np.float32)
        self.action_space = gym.spaces.Box(first.action_low, first.action_high, dtype=np.float32)
        self.seed = seed
        self.planners = [
            CEMPlanner(d, config, terminal_value, seed=None if seed is None else seed + i)
            for i, d in enumerate(self.dynamics)
        ]
        self._plans: list[_EnvPlan] = [_EnvPlan() for _ in self.dynamics]
        self._writer = None
        if tensorboard_log is not None:
            from torch.utils.tensorboard import SummaryWriter

            self._writer = SummaryWriter(tensorboard_log)
        self._global_step = 0
        # SB3 callbacks (EvalCallback, ...) read these from the "model" they are given.
        from stable_baselines3.common.logger import Logger

        self.num_timesteps = 0
        self.logger = Logger(folder=None, output_formats=[])
        self._env: Any = None
        if env is not None:
            self.bind_env(env)

    # -- SB3 API ------------------------------------------------------------------------------------

    def predict(
        self,
        observation: np.ndarray,
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
    ) -> tuple[np.ndarray, Any]:
        """Actions for ``observation`` (SB3's signature; ``state`` is passed through, the planner is
        seeded, so ``deterministic`` changes nothing)."""
        obs = self._check_observation(observation)
        batched = obs.ndim == 2
        obs = obs if batched else obs[None]
        n_envs = len(obs)
        bound = len(self.dynamics) > 1 or self.dynamics[0].bound_to_env
        if bound and n_envs != len(self.dynamics):
            raise ValueError(
                f"got {n_envs} observations for a policy bound to {len(self.dynamics)} "
                f"environment{'s' if len(self.dynamics) > 1 else ''} (one simulator each): pass one observation "
                "per bound environment"
            )
        while len(self._plans) < n_envs:  # a shared (learned) model serves any number of environments
            self._plans.append(_EnvPlan())
            self.planners.append(
                CEMPlanner(
                    self.dynamics[0], self.config, self.planners[0].terminal_value, self._env_seed(len(self.planners))
                )
            )
        starts = np.zeros(n_envs, dtype=bool) if episode_start is None else np.asarray(episode_start, bool).reshape(-1)
        actions = np.empty((n_envs, self.action_dim), dtype=np.float32)
        for i in range(n_envs):
            if starts[i]:
                self.reset(i)
            actions[i] = self._act(i, obs[i])
        self.num_timesteps += n_envs
        return (actions if batched else actions[0]), state

    def reset(self, env_index: int | None = None) -> None:
        """Forget the plan of one environment (all if None), as at an episode start."""
        indices = range(len(self._plans)) if env_index is None else [env_index]
        for i in indices:
            self._plans[i] = _EnvPlan()
            self._dynamics_of(i).reset()

    def set_random_seed(self, seed: int) -> None:
        """Restart all sampling from ``seed``, as if the policy had been built with it (SB3's name): environment
        i's planner from ``seed + i``, the dynamics' own noise from ``seed``. What the policy does from here
        then depends on ``seed`` and the observations alone, not on the episodes it planned before (so a
        resumed job repeats an uninterrupted one)."""
        self.seed = int(seed)
        for i, planner in enumerate(self.planners):
            planner.seed(self.seed + i)
        for dynamics in self.dynamics:
            dynamics.seed(self.seed)

    # -- diagnostics -----------------------------------------------------------------------------------

    def diagnostics(self, env_index: int = 0) -> list[StepDiagnostics]:
        """Per-step diagnostics of an environment's current episode, at most its last
        ``HISTORY_LIMIT`` steps (observed rewards are filled in one step late)."""
        return list(self._plans[env_index].history)

    # -- SB3 callbacks that expect an algorithm ---------------------------------------------------

    def bind_env(self, env: Any) -> MPCPolicy:
        """Bind the environment(s) the policy acts in; returns self.

        Args:
            env: a Gymnasium env (wrapped in a one-env ``DummyVecEnv``, as SB3 does), or an SB3
                ``VecEnv`` / Gymnasium vector env. A policy over simulators needs one env per simulator.

        Raises:
            ValueError: the envs' count or observation size does not match the policy's.
        """
        if not hasattr(env, "num_envs"):
            from stable_baselines3.common.vec_env import DummyVecEnv

            single = env
            env = DummyVecEnv([lambda: single])
        bound = len(self.dynamics) > 1 or self.dynamics[0].bound_to_env
        if bound and env.num_envs != len(self.dynamics):
            raise ValueError(
                f"MPCPolicy.bind_env: got {env.num_envs} environment(s) for a policy planning with "
                f"{len(self.dynamics)} simulator(s); bind the environments the simulators were built from"
            )
        shape = getattr(env.observation_space, "shape", None)
        if shape and shape[-1] != self.obs_dim:
            raise ValueError(
                f"MPCPolicy.bind_env: the environment's observations have {shape[-1]} values, the policy's "
                f"dynamics {self.obs_dim}; bind an environment of the task it plans on"
            )
        self._env = env
        return self

    @property
    def env(self) -> Any:
        """The (vectorised) environment bound with ``bind_env``, or None."""
        return self._env

    def get_env(self) -> Any:
        """The (vectorised) environment the policy is bound to, if any; SB3 callbacks ask for it."""
        return self._env

    def get_vec_normalize_env(self) -> None:
        """SB3's EvalCallback syncs normalisation statistics; a planner has none."""
        return None

    def set_logger(self, logger: Any) -> None:
        """Use an SB3 ``Logger`` (e.g. ``stable_baselines3.common.logger.configure(...)``) for diagnostics."""
        self.logger = logger

    def save(self, path: str) -> None:
        """Writes the planner config (a planner has no weights of its own)."""
        self.config.save(path if str(path).endswith(".json") else f"{path}.json")

    # -- internals ------------------------------------------------------------------------------------

    def _env_seed(self, index: int) -> int | None:
        return None if self.seed is None else self.seed + index

    def _dynamics_of(self, i: int) -> Dynamics:
        return self.dynamics[i] if len(self.dynamics) > 1 else self.dynamics[0]

    def _act(self, i: int, obs: np.ndarray) -> np.ndarray:
        plan, planner, dynamics = self._plans[i], self.planners[i], self._dynamics_of(i)
        self._record_observed(plan, dynamics, obs)
        replanned, elapsed = False, 0.0
        points, predicted = plan.points, plan.predicted_rewards
        if points is None or predicted is None or plan.steps_since_replan >= self.replan_every:
            points, predicted, elapsed = self._replan(plan, planner, dynamics, obs)
            replanned = True

        offset_s = plan.steps_since_replan * self.control_dt
        action = planner.grid.at(points, offset_s).numpy()
        action = np.clip(np.nan_to_num(action, nan=0.0), self.action_space.low, self.action_space.high)
        step_index = min(int((offset_s + 1e-9) // dynamics.dt), len(predicted) - 1)
        diag = StepDiagnostics(
            predicted_reward=float(predicted[step_index]),
            predicted_return=plan.predicted_return,
            planning_time_s=elapsed,
            replanned=replanned,
            n_valid=plan.n_valid,
        )
        plan.history.append(diag)
        if replanned:
            self._log("mpc/planning_time_s", elapsed)
            self._log("mpc/predicted_return", plan.predicted_return)
        self._log("mpc/predicted_reward", diag.predicted_reward)
        self._global_step += 1
        plan.steps_since_replan += 1
        plan.last_action = action.astype(np.float32)
        return plan.last_action

    def _record_observed(self, plan: _EnvPlan, dynamics: Dynamics, obs: np.ndarray) -> None:
        """The reward of the last executed step, now that its next observation is known."""
        if plan.last_action is not None and plan.history:
            observed = float(dynamics.reward(obs.astype(np.float64), plan.last_action.astype(np.float64)))
            plan.history[-1].observed_reward = observed
            self._log("mpc/observed_reward", observed)
            self._log("mpc/reward_discrepancy", plan.history[-1].reward_discrepancy)

    def _replan(
        self, plan: _EnvPlan, planner: CEMPlanner, dynamics: Dynamics, obs: np.ndarray
    ) -> tuple[torch.Tensor, torch.Tensor, float]:
        """Plan again from ``obs``, warm-started from the shifted current plan; returns the plan's points,
        its predicted rewards per dynamics step and the planning wall time. Where every rollout diverged
        the (shifted) previous plan is kept."""
        started = time.perf_counter()
        warm = None
        if plan.points is not None:
            warm = planner.grid.shifted(plan.points, plan.steps_since_replan * self.control_dt)
        result = planner.plan(dynamics.start_state(obs), warm)
        elapsed = time.perf_counter() - started
        # stacklevel 4: the warning points at the caller of predict (_replan <- _act <- predict <- caller).
        if result.n_valid == 0:
            warnings.warn(
                f"every one of {result.n_evaluated} planned rollouts diverged; keeping the previous plan",
                RuntimeWarning,
                stacklevel=4,
            )
            if warm is None or plan.predicted_rewards is None:
                plan.points = planner.initial_points()
                plan.predicted_rewards = torch.zeros(planner.grid.n_steps)
            else:
                plan.points = warm
        else:
            if result.n_valid < result.n_evaluated:
                warnings.warn(
                    f"{result.n_evaluated - result.n_valid} of {result.n_evaluated} planned rollouts diverged "
                    "and were discarded",
                    RuntimeWarning,
                    stacklevel=4,
                )
            plan.points, plan.predicted_rewards = result.points, result.predicted_rewards
            plan.predicted_return, plan.n_valid = result.predicted_return, result.n_valid
        plan.steps_since_replan = 0
        return plan.points, plan.predicted_rewards, elapsed

    def _log(self, tag: str, value: float | None) -> None:
        if value is None:
            return
        if self._writer is not None:
            self._writer.add_scalar(tag, value, self._global_step)
        self.logger.record_mean(tag, value)

    def _check_observation(self, observation: Any) -> np.ndarray:
        obs = np.asarray(observation, dtype=np.float32)
        if obs.ndim not in (1, 2) or obs.shape[-1] != self.obs_dim:
            raise ValueError(
                f"observation must have shape ({self.obs_dim},) or (n_envs, {self.obs_dim}), got {obs.shape}"
            )
        if not np.all(np.isfinite(obs)):
            raise ValueError("observation contains NaN or inf")
        return obs

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()
            self._writer = None

    def __repr__(self) -> str:
        return f"MPCPolicy({self.dynamics[0]!r}, {len(self.dynamics)} env(s), replan every {self.replan_every} steps)"


def true_model_policy(
    env: gym.Env | Any,
    config: PlannerConfig | None = None,
    seed: int | None = 0,
    n_threads: int | None = None,
    tensorboard_log: str | None = None,
    terminal_value: TerminalValue | None = None,
) -> MPCPolicy:
    """An ``MPCPolicy`` planning with the true simulator of ``env``: a Gymnasium env, or an
    SB3 ``DummyVecEnv`` / Gymnasium ``SyncVectorEnv`` of mbrl_gym envs (one simulator each).

    ``config`` defaults to the paper's Table 1 preset of the env's task; ``n_threads`` (the MuJoCo
    pool of each simulator) to the thread policy of ``mbrl_gym.common.threads``.
    """
    from mbrl_gym.planning.config import planner_preset
    from mbrl_gym.planning.simulator import SimulatorDynamics

    envs = list(getattr(env, "envs", [env]))
    bases = [e.unwrapped for e in envs]
    spec = bases[0].spec_task
    config = planner_preset(spec.name) if config is None else config
    dynamics = [
        SimulatorDynamics(b, dt=config.dynamics_dt, n_threads=n_threads, reward_options=config.reward_options)
        for b in bases
    ]
    return MPCPolicy(dynamics, config, bases[0].control_dt, terminal_value, seed, tensorboard_log, env=env)


def learned_model_policy(
    model: str | Any,
    config: PlannerConfig | None = None,
    task: str | None = None,
    control_dt: float | None = None,
    seed: int | None = 0,
    device: str | None = None,
    tensorboard_log: str | None = None,
    terminal_value: TerminalValue | None = None,
) -> MPCPolicy:
    """An ``MPCPolicy`` planning with a trained ensemble: a checkpoint path (``model.pt`` or
    its run folder) or a ``LearnedDynamics``.

    Args:
        model: the model to plan with.
        config: planner settings; default the Table 1 preset of ``task``.
        task: the task whose reward is planned on; default the one the model was trained for.
        control_dt: the environment's control step in seconds; default the planner's replan
            interval (the paper runs its environments at that step), or where the planner has
            none (tasks without a Table 1 preset) the control step of the model's data.
        seed: seeds the planner's sampling and the stochastic model's noise.
        device: torch device of the model (default CPU).

    A model loaded from a path rolls out in ``config.precision`` and scores with the reward of
    ``config.reward_options``; a ``LearnedDynamics`` given must already do both (``ValueError``
    otherwise).
    """
    from mbrl_gym.planning.config import planner_preset
    from mbrl_gym.planning.learned import LearnedDynamics

    if isinstance(model, LearnedDynamics):
        dynamics = model
    else:
        dynamics = LearnedDynamics.from_checkpoint(
            model,
            task=task,
            device=device,
            seed=0 if seed is None else seed,
            reward_options=None if config is None else config.reward_options,
        )
    if config is None:
        preset_task = task or dynamics.task
        if preset_task is None:
            raise ValueError("give the planner config or the task whose Table 1 preset to use")
        config = planner_preset(preset_task)
    if not isinstance(model, LearnedDynamics):
        dynamics.precision = config.precision  # a model loaded here runs in the planner's precision
    if control_dt is None:  # only None: a 0 passed in must be refused, not replaced by the default
        data_dt = dynamics.dt / dynamics.action_substeps
        control_dt = data_dt if config.replan_interval_s is None else config.replan_interval_s
    return MPCPolicy(dynamics, config, control_dt, terminal_value, seed, tensorboard_log)
