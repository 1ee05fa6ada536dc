"""One Gymnasium environment class for every dm_control suite task."""

from __future__ import annotations

import math
from typing import Any, Literal

import gymnasium as gym
import mujoco
import numpy as np
from shimmy.dm_control_compatibility import DmControlCompatibilityV0

from mbrl_gym._gl import INSTALL_HINT, render_unavailable_error
from mbrl_gym.envs.layout import ObservationLayout
from mbrl_gym.envs.task_spec import TaskSpec, check_control_dt, get_task_spec, load_dm_env, parse_task_name

RewardKind = Literal["dense", "task"]

# The physics state a planner restores: everything mj_step reads (time, qpos, qvel, act, ...).
FULL_PHYSICS = mujoco.mjtState.mjSTATE_FULLPHYSICS


class DMCEnv(gym.Env[np.ndarray, np.ndarray]):
    """A dm_control suite task as a Gymnasium environment with a flat float32 observation.

    Observations are dm_control's entries concatenated in dm_control's own order
    (``self.layout`` maps each key to its slice). Rewards are the task's batched reward
    (``reward="dense"``, the default where the task has one) or dm_control's own
    (``reward="task"``); ``info["task_reward"]`` always carries dm_control's. At the last step of
    an episode ``info`` holds the normalised scores (sum of rewards x 1000 / episode steps).

    Args:
        domain_name: dm_control domain, e.g. ``"cartpole"``.
        task_name: dm_control task, e.g. ``"swingup"``.
        control_timestep: seconds per ``step``; a whole multiple of the physics step. Default:
            dm_control's. The episode keeps its length in seconds, so its step count follows.
        reward: ``"dense"`` (the task's batched reward), ``"task"`` (dm_control's), or None for
            dense where the task has a batched reward and dm_control's otherwise.
        render_mode: None or ``"rgb_array"`` (offscreen; needs an OpenGL backend, e.g. OSMesa).
        render_width, render_height: frame size in pixels.
        camera_id: MuJoCo camera to render from.
        time_limit_s: episode length in seconds; default dm_control's (shorter ones suit smoke runs),
            ``math.inf`` for none. At least one control step; episodes last a whole number of control
            steps, the nearest to the limit (0.014 s at a 0.01 s step: 1 step).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 100}

    def __init__(
        self,
        domain_name: str,
        task_name: str,
        control_timestep: float | None = None,
        reward: RewardKind | None = None,
        render_mode: str | None = None,
        render_width: int = 320,
        render_height: int = 240,
        camera_id: int = 0,
        time_limit_s: float | None = None,
    ):
        self.spec_task: TaskSpec = get_task_spec(f"{domain_name}-{task_name}")
        if reward is None:
            reward = "dense" if self.spec_task.has_batched_reward else "task"
        if reward not in ("dense", "task"):
            raise ValueError(f"reward must be 'dense' or 'task', got {reward!r}")
        if reward == "dense" and not self.spec_task.has_batched_reward:
            raise ValueError(f"{self.spec_task.name} has no batched (dense) reward; use reward='task' for dm_control's")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        self.reward_kind: RewardKind = reward
        self.render_mode = render_mode

        physics_dt = self.spec_task.physics_dt
        control_dt = self.spec_task.default_control_dt if control_timestep is None else control_timestep
        self.n_substeps = check_control_dt(control_dt, physics_dt, self.spec_task.name)
        dm_env, _ = load_dm_env(domain_name, task_name, self.n_substeps * physics_dt)
        self._shimmy = DmControlCompatibilityV0(
            dm_env,
            render_mode=render_mode,
            render_kwargs={"width": render_width, "height": render_height, "camera_id": camera_id},
        )
        self._dm_env = dm_env
        self.control_dt = self.n_substeps * physics_dt
        _check_time_limit(time_limit_s, self.control_dt)
        self.time_limit_s = self.spec_task.time_limit_s if time_limit_s is None else float(time_limit_s)
        self.max_episode_steps = self.spec_task.episode_steps(self.control_dt, self.time_limit_s)
        self.metadata = {**self.metadata, "render_fps": max(1, round(1.0 / self.control_dt))}

        self.layout: ObservationLayout = self.spec_task.layout
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (self.layout.dim,), np.float32)
        self.action_space = gym.spaces.Box(self.spec_task.action_low, self.spec_task.action_high, dtype=np.float32)
        self._elapsed_steps = 0
        self._return_task = 0.0
        self._return_dense = 0.0
        self._needs_reset = True

    # -- Gymnasium API -------------------------------------------------------------------------

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        # shimmy reseeds dm_control's task RandomState, which draws the initial state.
        obs_dict, _ = self._shimmy.reset(seed=seed)
        self._elapsed_steps = 0
        self._return_task = 0.0
        self._return_dense = 0.0
        self._needs_reset = False
        return self.layout.flatten(obs_dict).astype(np.float32), {}

    def step(self, action: np.ndarray):
        if self._needs_reset:
            raise RuntimeError("call reset() before step() (the episode has ended or never started)")
        action = self._check_action(action)
        obs_dict, task_reward, terminated, _, _ = self._shimmy.step(action)
        obs64 = self.layout.flatten(obs_dict)
        task_reward = float(task_reward)
        info: dict[str, Any] = {"task_reward": task_reward}
        self._return_task += task_reward
        if self.spec_task.reward is not None:
            dense = float(self.spec_task.reward(obs64, action))
            info["dense_reward"] = dense
            self._return_dense += dense
        reward = info["dense_reward"] if self.reward_kind == "dense" else task_reward
        self._elapsed_steps += 1
        truncated = self.max_episode_steps is not None and self._elapsed_steps >= self.max_episode_steps
        terminated = bool(terminated) and not truncated
        if terminated or truncated:
            self._needs_reset = True
            info.update(self.episode_scores())
        return obs64.astype(np.float32), reward, terminated, truncated, info

    def episode_scores(self) -> dict[str, float]:
        """Normalised scores so far: sum of rewards x 1000 / episode steps (max 1000 at any step)."""
        # Unbounded episodes (no time limit) normalise by the steps taken so far.
        steps = max(1, self._elapsed_steps) if self.max_episode_steps is None else self.max_episode_steps
        scores = {"task_score": self._return_task * 1000.0 / steps}
        if self.spec_task.reward is not None:
            scores["dense_score"] = self._return_dense * 1000.0 / steps
        scores["score"] = scores["dense_score"] if self.reward_kind == "dense" else scores["task_score"]
        return scores

    def render(self):
        if self.render_mode is None:
            gym.logger.warn("render() called without render_mode; make the env with render_mode='rgb_array'")
            return None
        try:
            return self._shimmy.render()
        except RuntimeError as error:
            if render_unavailable_error(self.physics) is not None:
                raise  # already the install hint, from the headless physics
            raise RuntimeError(f"{INSTALL_HINT} ({type(error).__name__}: {error})") from error
        except ImportError as error:  # a backend's Python bindings missing
            raise RuntimeError(f"{INSTALL_HINT} ({type(error).__name__}: {error})") from error

    def close(self):
        if getattr(self, "_shimmy", None) is not None:
            self._shimmy.close()
            self._shimmy = None

    # -- the simulator, for planning --------------------------------------------------------------

    @property
    def dt(self) -> float:
        """Seconds per control step (Gymnasium's MuJoCo envs name it ``dt``)."""
        return self.control_dt

    @property
    def physics_dt(self) -> float:
        return self.spec_task.physics_dt

    @property
    def physics(self):
        """The dm_control ``Physics`` (live: reading is safe, writing changes the episode)."""
        return self._dm_env.physics

    @property
    def model(self) -> mujoco.MjModel:
        return self._dm_env.physics.model.ptr

    @property
    def data(self) -> mujoco.MjData:
        return self._dm_env.physics.data.ptr

    @property
    def state_size(self) -> int:
        """Length of ``get_state``: the full physics state plus the solver warm start (nv)."""
        return mujoco.mj_stateSize(self.model, FULL_PHYSICS) + self.model.nv

    def get_state(self) -> np.ndarray:
        """The simulator state as one float64 vector: ``mjSTATE_FULLPHYSICS`` then ``qacc_warmstart``.

        Restoring it with ``set_state`` makes the next steps bit-identical to continuing
        from here (the warm start seeds MuJoCo's constraint solver).
        """
        model, data = self.model, self.data
        full = np.empty(mujoco.mj_stateSize(model, FULL_PHYSICS))
        mujoco.mj_getState(model, data, full, FULL_PHYSICS)
        return np.concatenate([full, data.qacc_warmstart])

    def split_state(self, state: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(full_physics, warmstart)`` parts of states ``[..., state_size]`` (views, no copy)."""
        state = np.asarray(state, dtype=np.float64)
        if state.shape[-1:] != (self.state_size,):
            raise ValueError(f"{self.spec_task.name} states have size {self.state_size}, got shape {state.shape}")
        n_full = self.state_size - self.model.nv
        return state[..., :n_full], state[..., n_full:]

    def set_state(self, state: np.ndarray) -> np.ndarray:
        """Restore a ``get_state`` vector; returns the observation there (float32)."""
        full, warmstart = self.split_state(state)
        if full.ndim != 1:
            raise ValueError(f"set_state takes one state of shape ({self.state_size},), got {np.shape(state)}")
        if not np.all(np.isfinite(full)):
            raise ValueError("set_state got a state with NaN or inf")
        model, data = self.model, self.data
        mujoco.mj_setState(model, data, full, FULL_PHYSICS)
        data.qacc_warmstart[:] = warmstart
        # Derived quantities (positions, sensors) that observations read come from a forward pass.
        mujoco.mj_forward(model, data)
        return self.observation()

    def observation(self, dtype: type = np.float32) -> np.ndarray:
        """The observation of the current simulator state (float32 as ``step`` returns; pass
        ``np.float64`` for the unrounded values)."""
        obs = self._dm_env.task.get_observation(self._dm_env.physics)
        return self.layout.flatten(obs).astype(dtype, copy=False)

    # -- helpers ------------------------------------------------------------------------------------

    def _check_action(self, action: Any) -> np.ndarray:
        shape = (self.spec_task.action_dim,)
        expected = f"{self.spec_task.name} takes actions of shape {shape}"
        if action is None:
            raise ValueError(f"step() got None as the action; {expected}")
        try:
            array = np.asarray(action, dtype=np.float64)
        except (TypeError, ValueError) as error:
            raise ValueError(f"{expected}, got {action!r} ({type(action).__name__}): {error}") from None
        if array.shape != shape:
            if array.size == shape[0] and array.ndim <= 1:
                array = array.reshape(shape)
            else:
                raise ValueError(f"{expected}, got shape {array.shape}")
        if not np.all(np.isfinite(array)):
            raise ValueError(f"action contains NaN or inf: {action!r}")
        return array

    def __repr__(self) -> str:
        return f"DMCEnv({self.spec_task.name}, control_dt={self.control_dt:g} s, reward={self.reward_kind})"


def _check_time_limit(time_limit_s: Any, control_dt: float) -> None:
    if time_limit_s is None:
        return
    if isinstance(time_limit_s, bool) or not isinstance(time_limit_s, (int, float)) or math.isnan(time_limit_s):
        raise ValueError(f"time_limit_s must be a number of seconds (or None for dm_control's), got {time_limit_s!r}")
    if time_limit_s < control_dt * (1 - 1e-9):
        raise ValueError(
            f"time_limit_s={time_limit_s} s is shorter than one control step ({control_dt:g} s); "
            f"give at least {control_dt:g} s"
        )


def make_dmc_env(name: str, **kwargs: Any) -> DMCEnv:
    """A ``DMCEnv`` for ``cartpole-swingup`` or ``mbrl_gym/cartpole-swingup-v0`` (no wrappers)."""
    domain, task = parse_task_name(name)
    return DMCEnv(domain, task, **kwargs)


__all__ = ["DMCEnv", "make_dmc_env", "FULL_PHYSICS"]
