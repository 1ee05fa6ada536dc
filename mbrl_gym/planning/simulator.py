"""The true model: batched rollouts of the live environment's own MuJoCo model, in C, on a thread pool."""

from __future__ import annotations

import gymnasium as gym
import mujoco
import mujoco.batch
import numpy as np
import torch

from mbrl_gym.common.threads import check_threads, default_threads
from mbrl_gym.envs.dmc_env import FULL_PHYSICS, DMCEnv
from mbrl_gym.envs.observers import BatchedFields, observer_for
from mbrl_gym.envs.task_spec import check_control_dt
from mbrl_gym.planning.dynamics import Dynamics, Rollout

# Before a rollout, positions, velocities and their sensors are brought up to date at the start
# state, as dm_control's own stepping leaves them (mj_step1); the first substep continues from there.
_STAGE_VEL = mujoco.mjtStage.mjSTAGE_VEL.value
_TIME = mujoco.mjtState.mjSTATE_TIME
_INSTABILITY_WARNINGS = [
    int(w)
    for w in (mujoco.mjtWarning.mjWARN_BADQPOS, mujoco.mjtWarning.mjWARN_BADQVEL, mujoco.mjtWarning.mjWARN_BADQACC)
]
# MjData fields that are the state itself (recorded after a substep); all others are derived
# from the state a substep started at.
_STATE_FIELDS = frozenset({"qpos", "qvel", "act", "qacc_warmstart", "ctrl", "mocap_pos", "mocap_quat", "plugin_state"})
# Model fields that suite tasks rewrite at episode start (target positions and sizes).
_EPISODE_FIELDS = ("body_pos", "geom_pos", "geom_size", "site_pos", "site_size", "geom_rgba")


class SimulatorDynamics(Dynamics):
    """Rolls out action sequences through copies of a live ``DMCEnv``'s simulator.

    One ``mujoco.batch.Batch`` (a persistent pool of MjData on ``n_threads`` threads) steps every
    sequence at once; per control step one C call advances all copies and the task's batched
    observer and reward turn the results into observations and rewards, with no Python loop
    over particles or physics steps. Rollouts start from the environment's full physics state
    and solver warm start, so they are bit-identical to stepping the environment.

    Args:
        env: the environment whose simulator is copied (wrappers are unwrapped).
        dt: seconds per rollout step, a multiple of the physics step; default the env's control step.
        n_threads: threads of the MuJoCo pool; default the thread policy
            (``mbrl_gym.common.threads.default_threads``).
        reward_options: keyword options of the task's reward that rollouts are scored with
            (``PlannerConfig.reward_options``); default none, the environment's own batched reward.
    """

    bound_to_env = True

    def __init__(
        self,
        env: gym.Env,
        dt: float | None = None,
        n_threads: int | None = None,
        reward_options: dict[str, float] | None = None,
    ):
        base = env.unwrapped
        if not isinstance(base, DMCEnv):
            raise TypeError(f"SimulatorDynamics needs an mbrl_gym DMCEnv, got {type(base).__name__}")
        spec = base.spec_task
        if spec.reward is None:
            raise ValueError(f"{spec.name} has no batched reward, so it cannot be planned with")
        observer = observer_for(spec.domain, spec.task)
        if observer is None:
            raise ValueError(f"{spec.name} has no batched observer, so the simulator cannot predict its observations")
        derived = set(observer.fields) - _STATE_FIELDS
        if derived and base.model.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4:
            raise ValueError(
                f"{spec.name} integrates with RK4, whose recorded {sorted(derived)} are not those of the "
                "recorded state; its observer must read state fields only"
            )
        self.env = base
        self.spec = spec
        self.observer = observer
        reward = spec.reward_with(reward_options)
        assert reward is not None  # the spec's reward was checked above
        self.reward = reward
        self.obs_dim = spec.obs_dim
        self.action_dim = spec.action_dim
        self.action_low, self.action_high = spec.action_low, spec.action_high
        dt = base.control_dt if dt is None else dt
        self.n_substeps = check_control_dt(dt, spec.physics_dt, spec.name)
        self.dt = self.n_substeps * spec.physics_dt
        self.n_threads = check_threads(n_threads) or default_threads()
        self._batch: mujoco.batch.Batch | None = None
        self._fingerprint: bytes | None = None
        self._scratch = mujoco.MjData(base.model)
        self._out: dict | None = None
        sensor_stage = np.repeat(base.model.sensor_needstage, base.model.sensor_dim)
        self._acc_sensors = sensor_stage == mujoco.mjtStage.mjSTAGE_ACC.value

    # -- Dynamics ---------------------------------------------------------------------------------

    def start_state(self, observation: np.ndarray | None) -> np.ndarray:
        """The bound environment's state; ``observation`` must be the one it currently produces (None: the
        caller set the state itself and skips the check, as ``rank_plans`` does after restoring a state whose
        touch sensors differ from the recorded observation's)."""
        current = self.env.observation()
        if observation is not None and not np.allclose(observation, current, rtol=1e-4, atol=1e-4):
            raise ValueError(
                "the observation does not match the bound environment's simulator: a true-model planner "
                "plans for the environment it was built with (one SimulatorDynamics per environment)"
            )
        return self.env.get_state()

    def reset(self) -> None:
        self._fingerprint = None  # re-read the model at the next rollout

    def rollout(self, start: np.ndarray, actions: torch.Tensor) -> Rollout:
        actions_np = np.ascontiguousarray(actions.detach().cpu().numpy(), dtype=np.float64)
        if actions_np.ndim != 3 or actions_np.shape[2] != self.action_dim:
            raise ValueError(f"actions must be [B, T, {self.action_dim}], got {tuple(actions_np.shape)}")
        n_seq, horizon, _ = actions_np.shape
        batch = self._batch_for(n_seq)
        batch.warning[:] = 0  # counted from here, the start state's own checks included
        t0 = self._load_start(batch, np.asarray(start, dtype=np.float64))

        # One C call steps every sequence through all its substeps, plus one more: MuJoCo computes
        # positions and sensors inside a step from the state it starts at, so the fields of the
        # state reached after substep m are recorded by substep m + 1.
        n_sub = self.n_substeps
        n_total = horizon * n_sub + 1
        controls = np.repeat(actions_np, n_sub, axis=1)
        controls = np.concatenate([controls, controls[:, -1:]], axis=1)
        records = (*self.observer.fields, _TIME)
        out = batch.rollout(nstep=n_total, control=controls, record=records, out=self._records_out(n_seq, n_total))
        self._out = out

        after = np.arange(1, horizon + 1) * n_sub  # substeps completed at each control step
        arrays = {}
        for name in self.observer.fields:
            rows = after - 1 if name in _STATE_FIELDS else after
            values = out[name][:, rows]  # fancy indexing: a copy, safe to edit
            if name == "sensordata" and self._acc_sensors.any():
                # Acceleration sensors (touch) keep the value of the last substep, as in dm_control.
                values[..., self._acc_sensors] = out[name][:, after - 1][..., self._acc_sensors]
            arrays[name] = values.reshape(n_seq * horizon, *values.shape[2:])
        fields = BatchedFields(self.env.model, arrays)
        observations = self.observer(fields, self.spec.layout).reshape(n_seq, horizon, self.obs_dim)

        # MuJoCo resets an unstable simulation (NaN or huge state or acceleration) with a warning;
        # such a rollout is counted invalid, as is one whose clock does not read the expected time.
        expected = t0 + horizon * n_sub * self.spec.physics_dt
        valid = np.abs(out[_TIME][:, n_total - 2, 0] - expected) < 0.5 * self.spec.physics_dt
        valid &= batch.warning[:, _INSTABILITY_WARNINGS, 1].sum(axis=1) == 0
        valid &= np.isfinite(observations).all(axis=(1, 2))
        rewards = np.asarray(self.reward(observations, actions_np), dtype=np.float64)
        return Rollout(
            observations=torch.from_numpy(observations)[None],
            rewards=torch.from_numpy(rewards)[None],
            valid=torch.from_numpy(valid),
        )

    # -- internals ----------------------------------------------------------------------------------

    def _batch_for(self, n_seq: int) -> mujoco.batch.Batch:
        """The pool for ``n_seq`` simulations, rebuilt when the size or the task's model constants change."""
        model = self.env.model
        fingerprint = b"".join(np.ascontiguousarray(getattr(model, f)).tobytes() for f in _EPISODE_FIELDS)
        if self._batch is None or self._batch.nsim != n_seq or fingerprint != self._fingerprint:
            self._batch = mujoco.batch.Batch(model, nsim=n_seq, nthread=self.n_threads, persistent=True)
            self._fingerprint = fingerprint
        return self._batch

    def _records_out(self, n_seq: int, n_total: int) -> dict | None:
        """Last call's record buffers, reused when the shapes match (no reallocation per replan)."""
        out = self._out
        if out is None or next(iter(out.values())).shape[:2] != (n_seq, n_total):
            return None
        return out

    def _load_start(self, batch: mujoco.batch.Batch, start: np.ndarray) -> float:
        """Write one start state into every simulation; return its time."""
        if start.shape != (self.env.state_size,):
            raise ValueError(f"start state must have shape ({self.env.state_size},), got {start.shape}")
        if not np.all(np.isfinite(start)):
            raise ValueError("start state contains NaN or inf")
        full, warmstart = self.env.split_state(start)
        scratch = self._scratch
        mujoco.mj_setState(self.env.model, scratch, full, FULL_PHYSICS)
        for field in ("qpos", "qvel", "act", "mocap_pos", "mocap_quat", "plugin_state", "history"):
            source = getattr(scratch, field, None)
            if field in mujoco.batch.DATA_FIELDS and source is not None and np.size(source):
                batch.bind(field)[:] = source.reshape(-1)
        batch.bind("qacc_warmstart")[:] = warmstart
        batch.bind("time")[:] = scratch.time
        batch.forward(stage=_STAGE_VEL)
        return float(scratch.time)

    def close(self) -> None:
        self._batch = None
