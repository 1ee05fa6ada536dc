"""TorchRL interoperability: environments, the MPC policy as a TensorDict module, training from a replay buffer.

- ``make_torchrl_env``: any mbrl_gym task as a TorchRL env (``GymEnv`` for a name, ``GymWrapper``
  around a Gymnasium env you already hold), with an ``is_init`` flag at every episode start.
- ``MPCPolicyModule``: a ``MPCPolicy`` behind TensorDict keys, for
  ``SyncDataCollector`` and ``env.rollout``; ``true_model_module`` binds the simulator to the very
  Gymnasium env the TorchRL env steps.
- ``ReplayBufferSampler``: training windows for ``train_model`` drawn from a
  TorchRL replay buffer (1-step from any sampler, multi-step from a ``SliceSampler``).

This module imports TorchRL at import time; ``import mbrl_gym`` never imports it.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from tensordict import NestedKey, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.data import Composite, Unbounded
from torchrl.data.replay_buffers import ReplayBuffer, SliceSampler
from torchrl.envs import EnvBase, GymEnv, GymWrapper, InitTracker, TransformedEnv
from torchrl.envs.gym_like import BaseInfoDictReader

from mbrl_gym.envs.dmc_env import DMCEnv
from mbrl_gym.envs.task_spec import env_id, parse_task_name
from mbrl_gym.models.data import Trajectories
from mbrl_gym.planning.config import PlannerConfig
from mbrl_gym.planning.mpc_policy import MPCPolicy, true_model_policy

# Scalars DMCEnv puts in ``info``; the scores appear only at an episode's last step (0 elsewhere here).
INFO_KEYS = ("task_reward", "dense_reward", "task_score", "dense_score", "score")

__all__ = [
    "INFO_KEYS",
    "MPCPolicyModule",
    "ReplayBufferSampler",
    "gym_env_of",
    "make_torchrl_env",
    "trajectories_from_tensordict",
    "true_model_module",
]


def make_torchrl_env(
    task_or_env: str | gym.Env,
    *,
    info_keys: Sequence[str] = (),
    track_init: bool = True,
    device: str | torch.device | None = None,
    **env_kwargs: Any,
) -> EnvBase:
    """An mbrl_gym environment as a TorchRL env that passes ``torchrl.envs.utils.check_env_specs``.

    Args:
        task_or_env: a task name (``"cartpole-swingup"``) or id (``"mbrl_gym/cartpole-swingup-v0"``),
            made with ``torchrl.envs.GymEnv``; or a Gymnasium env of an mbrl_gym task, wrapped as is
            with ``GymWrapper`` (use this to plan with that env's simulator, see ``true_model_module``).
        info_keys: ``info`` scalars to copy into the TensorDict as float32 entries, any of
            ``INFO_KEYS`` (``dense_*`` only for tasks with a batched reward).
        track_init: append TorchRL's ``InitTracker``, which writes ``is_init`` = True at every reset;
            ``MPCPolicyModule`` reads it to start a new plan.
        device: the TorchRL env's device (default: TorchRL's).
        env_kwargs: keyword arguments of ``DMCEnv`` (``control_timestep``,
            ``reward``, ``time_limit_s``, ...), for a task name only.
    """
    if isinstance(task_or_env, str):
        domain, task = parse_task_name(task_or_env)
        base_env: EnvBase = GymEnv(env_id(domain, task), device=device, **env_kwargs)
    elif isinstance(task_or_env, gym.Env):
        if env_kwargs:
            raise ValueError(
                f"env keyword arguments {sorted(env_kwargs)} only apply to a task name; "
                "this Gymnasium env is already built"
            )
        if not isinstance(task_or_env.unwrapped, DMCEnv):
            raise TypeError(f"expected a Gymnasium env of an mbrl_gym task, got {task_or_env.unwrapped!r}")
        base_env = GymWrapper(task_or_env, device=device)
    else:
        raise TypeError(f"task_or_env must be a task name or a Gymnasium env, got {type(task_or_env).__name__}")

    if info_keys:
        keys = list(info_keys)
        unknown = [k for k in keys if k not in INFO_KEYS]
        if unknown:
            raise ValueError(f"unknown info keys {unknown}; mbrl_gym envs report {list(INFO_KEYS)}")
        unwrapped = gym_env_of(base_env).unwrapped
        if not isinstance(unwrapped, DMCEnv):  # a registered id of another package's env
            raise TypeError(f"info_keys need an mbrl_gym task's env, got {unwrapped!r}")
        spec_task = unwrapped.spec_task
        if not spec_task.has_batched_reward and any(k.startswith("dense") for k in keys):
            raise ValueError(f"{spec_task.name} has no dense reward, so no dense_reward / dense_score infos")
        base_env.set_info_dict_reader(_ScalarInfoReader(keys))
    return TransformedEnv(base_env, InitTracker()) if track_init else base_env


class _ScalarInfoReader(BaseInfoDictReader):
    """Copies float ``info`` entries into the TensorDict; a key absent from an info dict (every key at
    reset, the scores before the last step) reads 0, so each step has the same keys as the spec."""

    def __init__(self, keys: Sequence[str]):
        self.keys = list(keys)
        self._spec = Composite({k: Unbounded((), dtype=torch.float32) for k in self.keys}, shape=())

    def __call__(self, info_dict: dict[str, Any], tensordict: TensorDictBase) -> TensorDictBase:
        for key in self.keys:
            tensordict.set(key, torch.tensor(float(info_dict.get(key, 0.0)), dtype=torch.float32))
        return tensordict

    @property
    def info_spec(self) -> Composite:
        return self._spec


def gym_env_of(env: EnvBase) -> gym.Env:
    """The Gymnasium env a TorchRL env from ``make_torchrl_env`` steps (through any transforms)."""
    base = env.base_env if isinstance(env, TransformedEnv) else env
    # Batched envs resolve unknown attributes on their workers, so only a GymWrapper is asked.
    inner = getattr(base, "_env", None) if isinstance(base, GymWrapper) else None
    if not isinstance(inner, gym.Env):
        raise TypeError(f"{type(env).__name__} does not wrap a single Gymnasium env")
    return inner


class MPCPolicyModule(TensorDictModuleBase):
    """A ``MPCPolicy`` as a TensorDict module: reads observations, writes actions.

    Each call hands every environment's observation to ``MPCPolicy.predict`` with ``episode_start``
    taken from ``init_key``, so the per-environment warm-started plan is dropped exactly where TorchRL
    reset an environment (``SyncDataCollector`` resets at ``done`` and the ``InitTracker`` marks the
    reset observation). TensorDicts of any batch shape are accepted; their environments are numbered
    in row-major order, which must stay the same between calls (TorchRL's batched envs keep it).

    A call repeating the previous call's episode-start observations (every environment at
    ``is_init``) returns the previous actions without replanning: collectors call the policy once
    on the first observation before collecting, and this keeps their actions those of
    ``MPCPolicy.predict``. (Two back-to-back one-step episodes starting in bit-identical states
    would therefore repeat an action.)

    Args:
        policy: the planner. For the true model it must plan with the simulators of the very envs the
            TorchRL env steps (see ``true_model_module``).
        observation_key: where the flat observation ``[*batch, obs_dim]`` is read.
        action_key: where the action ``[*batch, action_dim]`` (float32) is written.
        init_key: the boolean episode-start flag ``[*batch, 1]`` written by ``InitTracker``.
    """

    def __init__(
        self,
        policy: MPCPolicy,
        observation_key: NestedKey = "observation",
        action_key: NestedKey = "action",
        init_key: NestedKey = "is_init",
    ):
        super().__init__()
        if not isinstance(policy, MPCPolicy):
            raise TypeError(f"policy must be an mbrl_gym MPCPolicy, got {type(policy).__name__}")
        self.policy = policy
        self.observation_key, self.action_key, self.init_key = observation_key, action_key, init_key
        self.in_keys = [observation_key, init_key]
        self.out_keys = [action_key]
        self._last_start: tuple[np.ndarray, np.ndarray] | None = None

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        observation = tensordict.get(self.observation_key, None)
        if observation is None:
            raise KeyError(f"the TensorDict has no observation under {self.observation_key!r}")
        is_init = tensordict.get(self.init_key, None)
        if is_init is None:
            # Without it a plan warm-started in one episode would leak into the next one.
            raise KeyError(
                f"the TensorDict has no episode-start flag {self.init_key!r}: build the env with "
                "make_torchrl_env(..., track_init=True) or append torchrl.envs.InitTracker()"
            )
        batch_shape = observation.shape[:-1]
        obs = observation.detach().reshape(-1, observation.shape[-1]).cpu().numpy()
        starts = is_init.detach().reshape(obs.shape[0], -1).any(-1).cpu().numpy()
        if starts.all() and self._last_start is not None and np.array_equal(self._last_start[0], obs):
            # A collector calls its policy once on the first reset observation to learn its outputs,
            # then again for the real first step. Replanning would advance the planner's random state,
            # so the same episode-start observation, asked twice in a row, gets the same action.
            actions = self._last_start[1]
        else:
            actions, _ = self.policy.predict(obs, episode_start=starts)
        self._last_start = (obs, actions) if starts.all() else None
        action = torch.as_tensor(actions, dtype=torch.float32, device=observation.device)
        tensordict.set(self.action_key, action.reshape(*batch_shape, self.policy.action_dim))
        return tensordict

    def reset_plans(self) -> None:
        """Forget every environment's plan (the next call starts fresh even without ``is_init``)."""
        self.policy.reset()
        self._last_start = None


def true_model_module(
    env: EnvBase, config: PlannerConfig | None = None, seed: int | None = 0, n_threads: int | None = None
) -> MPCPolicyModule:
    """``MPCPolicyModule`` planning with the simulator of the Gymnasium env inside ``env``.

    ``SimulatorDynamics`` copies the live physics state of one Gymnasium env at each replan, so the
    planner must be bound to the instance the TorchRL env steps; this looks it up through the wrapper.

    Args:
        env: a TorchRL env from ``make_torchrl_env`` (one environment, not batched).
        config: planner settings; default the task's Table 1 preset.
        seed: seeds the planner's sampling.
        n_threads: threads of the simulator's batched rollouts (default: the thread policy).
    """
    return MPCPolicyModule(true_model_policy(gym_env_of(env), config, seed=seed, n_threads=n_threads))


class ReplayBufferSampler:
    """Training windows for ``train_model`` drawn from a TorchRL replay buffer (a
    ``mbrl_gym.models.data.WindowSource``).

    The buffer holds TorchRL's step layout (``observation``, ``action``, ``("next", "observation")``),
    e.g. ``mbrl_gym.data.torchrl_io.replay_buffer`` or a collector's output.

    - Horizon 1 (the 1-step and likelihood losses): any sampler; each update draws
      ``n_members * batch`` steps with ``buffer.sample``.
    - Horizon H > 1 (the multi-step loss): the buffer's sampler must be a ``SliceSampler`` with
      ``num_slices = n_members * batch`` and ``strict_length=True``; each update draws that many
      contiguous H-step slices (``SliceSampler`` picks an episode uniformly, then a start in it).
      A varying horizon (``horizon_schedule="linear"``) works: the slice length is the request's.

    The buffer draws with its own random state (torch's global one unless the buffer was given a
    generator; ``train_model`` seeds it), so ``train_model``'s generator is not used here and a
    resumed run does not repeat the uninterrupted run's batches.

    Args:
        buffer: the replay buffer.
        dt: seconds per step of its data; when given, ``train_model`` checks it equals the model's dt
            (a replay buffer is not subsampled to a coarser model step).
        observation_key, action_key, next_observation_key: where the buffer keeps them.
        device: where the windows go (the model's device).
    """

    def __init__(
        self,
        buffer: ReplayBuffer,
        dt: float | None = None,
        observation_key: NestedKey = "observation",
        action_key: NestedKey = "action",
        next_observation_key: NestedKey = ("next", "observation"),
        device: str | torch.device = "cpu",
    ):
        if not isinstance(buffer, ReplayBuffer):
            raise TypeError(f"buffer must be a TorchRL ReplayBuffer, got {type(buffer).__name__}")
        if len(buffer) == 0:
            raise ValueError("the replay buffer is empty")
        if dt is not None and not dt > 0:
            raise ValueError(f"dt must be a positive number of seconds, got {dt!r}")
        self.buffer = buffer
        self.dt = dt
        self.keys = (observation_key, action_key, next_observation_key)
        self.device = torch.device(device)
        self.slices = isinstance(buffer.sampler, SliceSampler)

    def __len__(self) -> int:
        return len(self.buffer)

    def sample(
        self, n_members: int, batch: int, horizon: int, generator: torch.Generator | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Windows ``[n_members, batch, horizon + 1, O]`` and actions ``[n_members, batch, horizon, A]``.

        ``generator`` is accepted for the ``WindowSource`` signature and ignored (see the class notes).
        """
        n = n_members * batch
        if horizon > 1:
            if not self.slices:
                raise ValueError(
                    f"a {horizon}-step window needs contiguous steps: give the buffer a SliceSampler("
                    f"num_slices={n}, strict_length=True), or train with multi_step_horizon=1"
                )
            if self.buffer.sampler.num_slices != n:
                raise ValueError(
                    f"the buffer's SliceSampler draws num_slices={self.buffer.sampler.num_slices} slices per "
                    f"sample, but one update needs n_members * batch_size = {n}"
                )
        with warnings.catch_warnings():
            # The buffer's own batch_size is for its users; each update asks for what it needs.
            warnings.filterwarnings("ignore", message="Got conflicting batch_sizes", category=UserWarning)
            data = self.buffer.sample(n * horizon if self.slices else n)
        observation_key, action_key, next_key = self.keys
        obs, act, nxt = (data.get(k).to(self.device, torch.float32) for k in (observation_key, action_key, next_key))
        if obs.shape[0] != n * horizon:
            raise ValueError(
                f"the buffer returned {obs.shape[0]} steps for {n} windows of {horizon}: "
                "use SliceSampler(strict_length=True) and episodes at least that long"
            )
        obs, nxt = obs.reshape(n, horizon, -1), nxt.reshape(n, horizon, -1)
        act = act.reshape(n, horizon, -1)
        if horizon > 1 and not torch.equal(obs[:, 1:], nxt[:, :-1]):
            # A slice crossing an episode boundary (a missing episode key or done flag) would teach
            # the model a jump that never happens.
            raise ValueError(
                "the buffer's slices are not contiguous trajectories (observation t+1 differs from "
                "next observation t): set the SliceSampler's traj_key or end_key"
            )
        windows = torch.cat([obs, nxt[:, -1:]], dim=1)
        return (
            windows.reshape(n_members, batch, horizon + 1, -1),
            act.reshape(n_members, batch, horizon, -1),
        )


def trajectories_from_tensordict(
    data: TensorDictBase,
    dt: float,
    observation_key: NestedKey = "observation",
    action_key: NestedKey = "action",
    done_key: NestedKey = ("next", "done"),
) -> Trajectories:
    """The episodes in TorchRL step data, as ``Trajectories`` for ``train_model``.

    Args:
        data: steps in time order along the last batch dimension: a collector's batch ``[T]`` or
            ``[n_envs, T]``, or a replay buffer's storage ``[N]`` (``buffer[:]``) holding whole
            episodes one after another. A step with ``done`` ends an episode; steps after the last
            ``done`` of a row form a (shorter) episode of their own.
        dt: seconds per step.
        observation_key, action_key, done_key: where the steps keep them (the next observation is
            read under ``"next"``).
    """
    if data.batch_dims < 1 or data.numel() == 0:
        raise ValueError("no steps: expected a TensorDict with a time dimension")
    rows = data.reshape(-1, data.batch_size[-1])
    next_key = ("next", observation_key) if isinstance(observation_key, str) else ("next", *observation_key)
    observations, actions = [], []
    for row in rows.unbind(0):
        obs, nxt = row.get(observation_key), row.get(next_key)
        act, done = row.get(action_key), row.get(done_key).reshape(len(row), -1).any(-1)
        ends = (torch.nonzero(done).flatten() + 1).tolist()
        if not ends or ends[-1] != len(row):
            ends.append(len(row))
        start = 0
        for end in ends:
            observations.append(torch.cat([obs[start:end], nxt[end - 1 : end]]).float().numpy())
            actions.append(act[start:end].float().numpy())
            start = end
    return Trajectories(observations, actions, float(dt))
