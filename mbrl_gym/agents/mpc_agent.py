"""Model-based control in the loop: an agent that learns a dynamics ensemble from its own MPC experience.

``MPCAgent`` has Stable-Baselines3's algorithm surface (``learn``, ``predict``, ``save``/``load``,
``get_env``, ``set_logger``, SB3 callbacks) around the library's own parts: the data it gathers are
``Episode``s written to a Minari dataset, the model is a ``DynamicsEnsemble`` fitted by ``Trainer``, and
it acts with ``MPCPolicy`` over ``LearnedDynamics``. One round of ``learn``:

1. act: ``episodes_per_round`` episodes in the real environment with MPC on the current model (the
   first round acts at random, or starts from a given dataset instead);
2. keep: append them to the agent's data (episode files, and the Minari dataset rewritten whole);
3. fit: retrain the ensemble on all data so far (a fresh one, or from the previous round's weights with
   ``warm_start``), validating on blocks held out of every episode and keeping the best validation's
   model, or with ``validation_every = 0`` training on everything and keeping the final weights; with
   ``AgentConfig.value``, refit a terminal value on the same data (``agents.value``), which the next
   round's plans add at their horizon.

Every episode has its own environment and planner seeds and every round its own training seed, all
drawn from ``AgentConfig.seed``; with ``out_dir`` each finished episode and each training's
checkpoints are on disk, so a run killed at any point and started again with the same arguments
ends with the same data and model as one that never stopped.
"""

from __future__ import annotations

import contextlib
import io
import json
import tempfile
import time
import zipfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from mbrl_gym.agents.agent_folder import MODEL_FILE, VALUE_FILE, AgentFolder, DatasetInfo, is_own
from mbrl_gym.agents.config import AgentConfig
from mbrl_gym.agents.exploration import ColoredNoisePolicy, UniformRandomPolicy
from mbrl_gym.agents.value import (
    ValueEnsemble,
    fit_value,
    load_value,
    planner_config_for,
    save_value,
    value_bytes,
)
from mbrl_gym.common.device import resolve_device
from mbrl_gym.common.io import atomic_write_bytes
from mbrl_gym.common.timesteps import multiple_of
from mbrl_gym.data.episode import Episode, EpisodeRecorder
from mbrl_gym.data.wrappers import derive_seed
from mbrl_gym.envs.task_spec import TaskSpec, get_task_spec
from mbrl_gym.models.checkpoint import load_model, model_bytes
from mbrl_gym.models.config import ModelConfig
from mbrl_gym.models.data import MixedWindowSampler, Trajectories, mixed_training
from mbrl_gym.models.ensemble import DynamicsEnsemble
from mbrl_gym.models.trainer import FitResult, Trainer, evaluate_model
from mbrl_gym.planning.learned import LearnedDynamics
from mbrl_gym.planning.mpc_policy import MPCPolicy

AGENT_FILE = "agent.json"
# Seed streams of one agent (derive_seed(seed, stream, index)): independent, and stable under resume.
_ENV_STREAM, _PLANNER_STREAM, _TRAINING_STREAM, _RANDOM_STREAM, _VALUE_STREAM = 1, 2, 3, 4, 5


class MPCAgent:
    """Learns a dynamics ensemble from its own experience and acts with CEM-MPC on it.

    Args:
        env: the environment: a task name (``"cartpole-swingup"``), an mbrl_gym Gymnasium env, or an SB3
            ``VecEnv`` of one such env. Made from a name, it runs at ``config.control_dt``.
        config: what to do each round; default ``AgentConfig(task=<the env's task>)``.
        out_dir: the run folder. Everything the agent learns goes there as it goes (episodes, the Minari
            dataset, every round's training, TensorBoard), and an agent built on a folder that holds a run
            continues it. None: in memory only.
        init_dataset: a dataset to start from instead of random episodes: anything ``load_episodes`` takes
            (a ``collect`` output folder, a Minari id or path); its episodes join the agent's data.
        init_model: a trained model of the task (``model.pt`` or its ``train-model`` folder) that the first
            training continues from (validated before its first update, so it is kept where the training
            does not improve on it) instead of a fresh ensemble; its configuration is the agent's model.
            With ``init_dataset`` the model it was trained on, the loop starts where an offline study ended.
        tensorboard_log: folder of the TensorBoard logs (SB3's argument); default ``out_dir/tensorboard``.
        verbose: 0 silent, 1 one line per round (SB3's logger to stdout as well).
        device: torch device of the model.
        progress: tqdm bars for the trainings.
    """

    def __init__(
        self,
        env: gym.Env | Any | str,
        config: AgentConfig | None = None,
        *,
        out_dir: str | Path | None = None,
        init_dataset: Any = None,
        init_model: str | Path | None = None,
        tensorboard_log: str | None = None,
        verbose: int = 1,
        device: str = "cpu",
        progress: bool = False,
    ):
        task = config.task if config is not None else None
        self.env, base = _vec_env(env, task, config)
        self.spec: TaskSpec = base.spec_task
        config = AgentConfig(task=self.spec.name) if config is None else config
        if get_task_spec(config.task).name != self.spec.name:
            raise ValueError(f"AgentConfig.task is {config.task!r} but the environment runs {self.spec.name}")
        if self.spec.reward is None:
            raise ValueError(f"{self.spec.name} has no batched reward, so an agent cannot plan on it")
        if config.initial_episodes == 0 and init_dataset is None:
            raise ValueError("AgentConfig.initial_episodes is 0 and no init_dataset is given: the agent has no data")
        self.control_dt = float(base.control_dt)
        self.episode_steps: int | None = base.max_episode_steps
        self.init_model = None if init_model is None else str(init_model)
        self._start_model: DynamicsEnsemble | None = None
        if self.init_model is not None:
            self._start_model = self._load_init_model(self.init_model, config.model)
            config = config.replace(model=self._start_model.config)
        self.config = config.resolved(self.control_dt)
        assert self.config.planner is not None
        # What the planner maximises (and the terminal value learns to sum): the task's reward with the
        # planner's options; the episodes' recorded rewards stay the environment's.
        self.planning_reward = self.spec.reward_with(self.config.planner.reward_options)
        if self.config.own_data_fraction is not None and init_dataset is None:
            raise ValueError(
                "AgentConfig.own_data_fraction shares each batch between an initial dataset and the agent's own "
                "episodes, and no init_dataset is given: give one, or leave the fraction None"
            )
        self._check_steps()
        self.device = torch.device(device)
        self.verbose, self.progress = verbose, progress
        self.tensorboard_log = tensorboard_log
        self.init_dataset = None if init_dataset is None else str(init_dataset)
        self.folder = AgentFolder(out_dir) if out_dir is not None else None
        self.episodes: list[Episode] = []
        self.rounds: list[dict[str, Any]] = []  # one row per finished training
        self.model: DynamicsEnsemble | None = None
        self.value: ValueEnsemble | None = None
        self.num_timesteps = 0
        self.policy: MPCPolicy | None = None
        self._random = UniformRandomPolicy(self.spec.action_low, self.spec.action_high, self.config.seed)
        self._last_obs: np.ndarray | None = None
        self._last_episode_starts = np.ones(1, dtype=bool)
        self._logger: Any = None
        if self.folder is not None:
            self._open_folder()
        if not self.episodes and self.init_dataset is not None:
            self._add_initial_dataset()

    # -- SB3's algorithm surface ----------------------------------------------------------------------

    def learn(
        self,
        total_timesteps: int,
        callback: Any = None,
        log_interval: int = 1,
        tb_log_name: str = "MPCAgent",
        progress_bar: bool = False,
    ) -> MPCAgent:
        """Run rounds until the agent has taken ``total_timesteps`` environment steps in all (the last
        round's episodes are finished; steps of an initial dataset do not count).

        Unlike SB3's default, the count is the agent's whole life, not this call's: an agent resumed from
        its ``out_dir`` and called with the same total continues where the killed run stopped, and to
        train further you pass a larger total.

        Args:
            total_timesteps: environment steps, counting every earlier ``learn`` and the resumed run's.
            callback: SB3 callback(s) (a ``BaseCallback``, a list of them, or a function of
                ``(locals, globals)``); called at every environment step. Returning False stops ``learn``: an
                episode stopped before its end is not kept; one stopped at its last step is, and its round's
                training is left to the next ``learn`` call (as a killed run's would be).
            log_interval: rounds between logger dumps (scores, model validation, replan time, data size).
            tb_log_name: name of the TensorBoard run.
            progress_bar: a tqdm bar over the environment steps.
        """
        if total_timesteps < 0:
            raise ValueError(f"total_timesteps must be >= 0, got {total_timesteps}")
        callback = self._setup_learn(total_timesteps, callback, tb_log_name, progress_bar)
        with self.folder.lock() if self.folder is not None else contextlib.nullcontext():
            return self._learn(total_timesteps, callback, log_interval)

    def _learn(self, total_timesteps: int, callback: Any, log_interval: int) -> MPCAgent:
        callback.on_training_start(locals(), globals())
        try:
            round_index = len(self.rounds)
            # A round whose episodes are (partly) kept but whose training is not is finished first, whatever
            # the total: it is where a killed run stopped. Round 0 (the first model) always runs.
            while round_index == 0 or self._round_started(round_index) or self.num_timesteps < total_timesteps:
                if not self._collect(round_index, callback):
                    break
                self._fit(round_index, log_interval)
                round_index += 1
        finally:
            callback.on_training_end()
        return self

    def predict(
        self,
        observation: np.ndarray,
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
    ) -> tuple[np.ndarray, Any]:
        """MPC on the current model (SB3's signature; the planner is seeded, ``deterministic`` changes nothing).

        Before its first model the agent acts as in its first round, uniformly at random within the
        bounds (as an SB3 algorithm acts with its untrained policy), so callbacks that evaluate early work.
        """
        if self.policy is None:
            return self._random.predict(observation, state, episode_start, deterministic)
        return self.policy.predict(observation, state, episode_start, deterministic)

    def get_env(self) -> Any:
        """The (vectorised) environment the agent acts in."""
        return self.env

    def get_vec_normalize_env(self) -> None:
        """SB3's EvalCallback syncs normalisation statistics; the agent's observations are raw."""
        return None

    @property
    def logger(self) -> Any:
        if self._logger is None:
            from stable_baselines3.common.logger import Logger

            self._logger = Logger(folder=None, output_formats=[])
        return self._logger

    def set_logger(self, logger: Any) -> None:
        """Log to an SB3 ``Logger`` (``stable_baselines3.common.logger.configure(...)``) instead of the default."""
        self._logger = logger
        self._custom_logger = True

    def save(self, path: str | Path) -> Path:
        """Write the agent (its config and current model; not its data, as SB3 leaves out replay buffers)
        to one zip file, ``path`` with ``.zip`` added where it has no suffix; returns the file's path."""
        if self.model is None:
            raise RuntimeError("the agent has no model yet: nothing to save (call learn() first)")
        path = Path(path)
        path = path if path.suffix else path.with_suffix(".zip")
        buffer = io.BytesIO()
        with zipfile.ZipFile(buffer, "w") as archive:
            archive.writestr(AGENT_FILE, self.config.to_json())
            archive.writestr(MODEL_FILE, model_bytes(self.model, self._model_meta()))
            if self.value is not None:
                archive.writestr(VALUE_FILE, value_bytes(self.value, {"task": self.spec.name}))
        atomic_write_bytes(path, buffer.getvalue())
        return path

    @classmethod
    def load(cls, path: str | Path, env: gym.Env | Any | str | None = None, **kwargs: Any) -> MPCAgent:
        """An agent saved with ``save`` (a zip file), or a run folder's agent as it stands (its last model).

        Args:
            path: the zip file, or an ``out_dir`` folder.
            env: the environment to act in; default one made for the saved task.
            kwargs: other ``MPCAgent`` arguments (``device``, ``verbose``, ...).

        Raises:
            ValueError: ``path`` is neither a saved agent nor an agent's run folder.
        """
        path = Path(path)
        if path.is_dir():
            record = AgentFolder(path).saved_config()
            if record is None or "agent" not in record:
                raise ValueError(
                    f"{path} is not an MPCAgent run folder (no agent config.json); give a saved agent's .zip"
                )
            config = AgentConfig.from_dict(record["agent"])
            # The folder's record names the dataset and model the run started from; they are part of what it holds.
            kwargs.setdefault("init_dataset", record.get("init_dataset"))
            kwargs.setdefault("init_model", record.get("init_model"))
            return cls(config.task if env is None else env, config, out_dir=path, **kwargs)
        try:
            with zipfile.ZipFile(path) as archive:
                config = AgentConfig.from_dict(json.loads(archive.read(AGENT_FILE).decode()))
                weights = archive.read(MODEL_FILE)
                value = archive.read(VALUE_FILE) if config.value is not None else None
        except (zipfile.BadZipFile, KeyError, UnicodeDecodeError, json.JSONDecodeError) as error:
            raise ValueError(f"{path} is not a saved MPCAgent ({error}); save one with MPCAgent.save") from None
        agent = cls(config.task if env is None else env, config, **kwargs)
        remedy = f"save the agent again ({path})"
        with tempfile.TemporaryDirectory() as scratch:
            Path(scratch, MODEL_FILE).write_bytes(weights)
            model = load_model(Path(scratch, MODEL_FILE), agent.device, remedy=remedy)[0]
            if value is not None:
                Path(scratch, VALUE_FILE).write_bytes(value)
                agent.value = load_value(Path(scratch, VALUE_FILE), remedy=remedy)
            agent._set_model(model)
        return agent

    # -- the rounds -------------------------------------------------------------------------------------

    def _collect(self, round_index: int, callback: Any) -> bool:
        """Act for one round (random in round 0, MPC after), keeping each episode; False where a callback
        stopped training. Episodes of the round already kept (a resumed run) are not run again."""
        if round_index == 0:
            wanted = 0 if self.init_dataset is not None else self.config.initial_episodes
        else:
            wanted = self.config.episodes_per_round
        done = len(self._acted(round_index))
        for _ in range(wanted - done):
            episode, go_on = self._run_episode(len(self.episodes), round_index, callback)
            if episode is not None:
                self._keep(episode)
            if not go_on:
                if episode is not None and self.folder is not None:
                    self._write_state()  # the dataset and the plot hold the kept episode before its round trains
                return False
        return True

    def _round_started(self, round_index: int) -> bool:
        return bool(self._acted(round_index))

    def _acted(self, round_index: int) -> list[Episode]:
        """The episodes the agent itself ran in round ``round_index`` (not an initial dataset's, also round 0)."""
        return [e for e in self.own_episodes() if e.metadata.get("round") == round_index]

    def _run_episode(self, index: int, round_index: int, callback: Any) -> tuple[Episode | None, bool]:
        """Episode ``index`` of the agent's data, from its own seeds, and whether to go on. A callback that stops
        at the episode's last step keeps it (it is whole); one that stops before gives None (nothing kept)."""
        env_seed = derive_seed(self.config.seed, _ENV_STREAM, index)
        policy: Any
        if round_index == 0:
            random_seed = derive_seed(self.config.seed, _RANDOM_STREAM, index)
            low, high, beta = self.spec.action_low, self.spec.action_high, self.config.initial_noise_beta
            if beta == 0:
                policy = UniformRandomPolicy(low, high, random_seed)
            else:
                policy = ColoredNoisePolicy(low, high, beta, self.episode_steps or 1000, random_seed)
        else:
            policy = self._mpc(round_index, derive_seed(self.config.seed, _PLANNER_STREAM, index))
        callback.on_rollout_start()
        started = time.perf_counter()
        self.env.seed(env_seed)
        obs = self.env.reset()
        self._last_obs, self._last_episode_starts = obs, np.ones(1, dtype=bool)
        recorder = EpisodeRecorder(obs[0], info_keys=("task_reward",))
        while True:
            action, _ = policy.predict(self._last_obs, episode_start=self._last_episode_starts)
            action = np.asarray(action, dtype=np.float32).reshape(1, -1)
            new_obs, step_rewards, dones, infos = self.env.step(action)
            self.num_timesteps += 1
            callback.update_locals(
                {"actions": action, "new_obs": new_obs, "rewards": step_rewards, "dones": dones, "infos": infos}
            )
            done = bool(dones[0])
            go_on = callback.on_step()
            if not go_on and not done:
                self.num_timesteps -= len(recorder) + 1  # the unfinished episode is not kept
                return None, False
            truncated = done and bool(infos[0].get("TimeLimit.truncated", False))
            # a vectorised env resets at the end: the episode's last observation is the terminal one
            observation = infos[0]["terminal_observation"] if done else new_obs[0]
            recorder.step(action[0], step_rewards[0], observation, done and not truncated, truncated, infos[0])
            self._last_obs, self._last_episode_starts = new_obs, dones
            if done:
                break
        callback.on_rollout_end()
        info = infos[0]
        metadata = {k: float(info[k]) for k in ("score", "task_score") if k in info}
        metadata.update(round=round_index, wall_s=time.perf_counter() - started)
        if isinstance(policy, MPCPolicy):
            history = policy.diagnostics()
            replans = [d.planning_time_s for d in history if d.replanned]
            gaps = [d.reward_discrepancy for d in history if d.reward_discrepancy is not None]
            metadata.update(replan_time_s=float(np.median(replans)), reward_discrepancy=float(np.mean(gaps)))
        return recorder.episode(id=index, seed=env_seed, metadata=metadata), go_on

    def _mpc(self, mpc_round: int, seed: int) -> MPCPolicy:
        """MPC with the current model, as planned in round ``mpc_round``, seeded with ``seed``."""
        assert self.model is not None
        dynamics = LearnedDynamics(
            self.model,
            self.planning_reward,
            self.spec.action_low,
            self.spec.action_high,
            action_substeps=self._action_substeps(),
            device=self.device,
            seed=seed,
            task=self.spec.name,
        )
        planner = self.config.planner_for_round(mpc_round)
        if self.value is None:
            return MPCPolicy(dynamics, planner, self.control_dt, seed=seed, env=self.env)
        planner = planner_config_for(self.value, planner, dynamics.dt)
        return MPCPolicy(dynamics, planner, self.control_dt, self.value.terminal_value, seed=seed, env=self.env)

    def _fit(self, round_index: int, log_interval: int) -> FitResult:
        """Train on every episode so far: round 0 from the ``init_model`` where given, later rounds from the
        previous round's model where ``warm_start``, each batch mixed by ``own_data_fraction`` where set."""
        config = self.config
        assert config.model is not None and config.training is not None
        data = _trajectories(self.episodes, self.control_dt)
        newest = self._newest_episodes_mse(round_index)  # before training: the model that planned them
        if config.validation_every == 0:
            train = test = data
            block = None
        else:
            # Episodes shorter than validation_every blocks (short runs) get shorter blocks, so each still has one.
            longest = max(len(e) for e in self.episodes)
            block = max(1, min(round(config.validation_block_s / self.control_dt), longest // config.validation_every))
            train, test = data.holdout_blocks(block, config.validation_every)
        training = config.training.replace(seed=derive_seed(config.seed, _TRAINING_STREAM, round_index) % 2**31)
        warm = self.model if config.warm_start else None
        if round_index == 0 and self._start_model is not None:
            warm = self._start_model
        sampler, test_shares = self._mixture(block) or (None, None)
        trainer = Trainer(
            train, test, config.model, training, sampler=sampler, warm_start=warm, test_shares=test_shares
        )
        out = None if self.folder is None else self.folder.model_dir(round_index)
        meta = {
            "task": self.spec.name,
            "observation_layout": self.spec.layout.sizes(),
            "agent_round": round_index,
            "train_transitions": train.n_transitions,
            "test_transitions": test.n_transitions,
        }
        started = time.perf_counter()
        fit = trainer.fit(out, meta, progress=self.progress)
        row = self._round_row(round_index, fit, time.perf_counter() - started)
        row["newest_trajectory_mse"] = newest
        if config.value is not None:
            row.update(self._fit_value(round_index, data.subsample(self._action_substeps())))
        self._set_model(fit.model)
        self.rounds.append(row)
        if self.folder is not None:
            self._write_state()
        self._log_round(row, dump=(len(self.rounds) % max(1, log_interval) == 0))
        return fit

    def _mixture(self, block: int | None) -> tuple[MixedWindowSampler, list[tuple[Trajectories, float]]] | None:
        """The training windows and validation of an agent with ``own_data_fraction``: that share of each
        batch from its own episodes' training blocks, the rest from the initial dataset's, and the validation
        weighted alike over the two groups' held-out blocks (pooled, the dataset's blocks would outvote the
        agent's and keep the model that ignores them). None where windows are drawn alike.

        Each group is split as the pooled data are (``block`` steps, the same phases: the dataset's episodes
        come first), so the data statistics stay the pooled data's. ``block`` None: nothing held out. A group
        too short to hold out a block at its phases (the agent's first short episode) trains on all of it and
        the validation is the other group's alone."""
        config = self.config
        assert config.training is not None
        fraction = config.own_data_fraction
        given = [e for e in self.episodes if not is_own(e)]
        own = self.own_episodes()
        if fraction is None or not given or not own:
            return None
        groups = []
        for group, phase, share in ((given, 0, 1 - fraction), (own, len(given), fraction)):
            train = _trajectories(group, self.control_dt)
            test: Trajectories | None = train
            if block is not None:
                try:
                    train, test = train.holdout_blocks(block, config.validation_every, first_phase=phase)
                except ValueError:  # episodes too short for a held-out block at their phases: no validation share
                    test = None
            groups.append((train, test, share))
        device = resolve_device(config.training.device, "TrainingConfig.device")
        return mixed_training(groups, config.training.multi_step_horizon, device, substeps=self._action_substeps())

    def _fit_value(self, round_index: int, data: Trajectories) -> dict[str, float]:
        """Refit the terminal value on ``data`` (every episode, at the model's step) from the previous round's,
        save it with the round's model; the metrics for the round's row."""
        assert self.config.value is not None
        value_config = self.config.value.replace(seed=derive_seed(self.config.seed, _VALUE_STREAM, round_index) % 2**31)
        terminated = [bool(e.terminations[-1]) for e in self.episodes]
        started = time.perf_counter()
        fit = fit_value(
            data, reward=self.planning_reward, config=value_config, warm_start=self.value, terminated=terminated
        )
        self.value = fit.value
        if self.folder is not None:
            meta = {"task": self.spec.name, "agent_round": round_index}
            save_value(fit.value, self.folder.value_path(round_index), meta=meta)
        return {
            "value_td_error_rms": fit.metrics["td_error_rms"],
            "value_min": fit.metrics["value_min"],
            "value_max": fit.metrics["value_max"],
            "value_s": time.perf_counter() - started,
        }

    def _newest_episodes_mse(self, round_index: int) -> float | None:
        """The current model's trajectory MSE on the episodes acted in ``round_index`` (the ones it planned and
        was never trained on); None before the first model."""
        acted = self._acted(round_index)
        if self.model is None or not acted or self.config.training is None:
            return None
        newest = Trajectories([e.observations for e in acted], [e.actions for e in acted], self.control_dt)
        k = multiple_of(self.model.config.dt, self.control_dt) or 1
        metrics = evaluate_model(self.model, newest.subsample(k), self.config.training.trajectory_horizon_s)
        return float(metrics["trajectory_mse"])

    def _round_row(self, round_index: int, fit: FitResult, train_s: float) -> dict[str, Any]:
        acted = self._acted(round_index)
        best = fit.best
        return {
            "round": round_index,
            "episodes": [int(e.id) for e in acted if e.id is not None],
            "env_steps": self.num_timesteps,
            "transitions": sum(len(e) for e in self.episodes),
            "task_scores": [e.metadata.get("task_score") for e in acted],
            "scores": [e.metadata.get("score") for e in acted],
            "replan_time_s": [e.metadata.get("replan_time_s") for e in acted if "replan_time_s" in e.metadata],
            "reward_discrepancy": [
                e.metadata["reward_discrepancy"] for e in acted if "reward_discrepancy" in e.metadata
            ],
            "model_trajectory_mse": best["trajectory_mse"],
            "model_one_step_mse": best["one_step_mse"],
            "model_best_update": fit.best_update,
            "model_updates": fit.final["update"],
            "train_s": train_s,
        }

    # -- data ---------------------------------------------------------------------------------------

    def _keep(self, episode: Episode) -> None:
        self.episodes.append(episode)
        if self.folder is not None:
            self.folder.keep(episode)

    def _load_init_model(self, path: str, model: ModelConfig | None) -> DynamicsEnsemble:
        """The ``init_model`` checkpoint, checked against the task and a model config the caller gave."""
        start, meta = load_model(path, "cpu", remedy="give a model trained with mbrl-gym train-model on this task")
        task = meta.get("task")
        if task is not None and get_task_spec(task).name != self.spec.name:
            raise ValueError(f"init_model {path} is a model of {task}; this agent runs {self.spec.name}")
        if start.obs_dim != self.spec.obs_dim or start.action_dim != self.spec.action_dim:
            raise ValueError(
                f"init_model {path} maps ({start.obs_dim}, {start.action_dim}) observations and actions; "
                f"{self.spec.name} has ({self.spec.obs_dim}, {self.spec.action_dim})"
            )
        if model is not None and model != start.config:
            raise ValueError(
                f"AgentConfig.model is {model}, but init_model {path} is a {start.config}: leave AgentConfig.model "
                "unset (the init model's is taken) or give the same"
            )
        return start

    def _add_initial_dataset(self) -> None:
        from mbrl_gym.data.loader import load_episodes

        loaded = load_episodes(self.init_dataset, task=self.spec.name)
        loaded.check_compatible(self.spec, control_dt=self.config.model.dt if self.config.model else None)
        if loaded.info.control_dt is None or multiple_of(float(loaded.info.control_dt), self.control_dt) != 1:
            raise ValueError(
                f"the initial dataset {self.init_dataset} was recorded at a control step of "
                f"{loaded.info.control_dt} s, the agent's environment runs at {self.control_dt} s: record it at the "
                "same step"
            )
        for source in loaded:
            self._keep(
                Episode(
                    observations=np.asarray(source.observations, dtype=np.float32),
                    actions=np.asarray(source.actions, dtype=np.float32),
                    rewards=np.asarray(source.rewards, dtype=np.float64),
                    terminations=np.asarray(source.terminations, dtype=bool),
                    truncations=np.asarray(source.truncations, dtype=bool),
                    id=len(self.episodes),
                    seed=source.seed,
                    snapshot=source.snapshot,
                    metadata={"round": 0, "source": str(self.init_dataset)},
                )
            )

    def dataset_episodes(self) -> list[Episode]:
        """Every episode of the agent's data, in the order it was gathered (an initial dataset's first)."""
        return list(self.episodes)

    def own_episodes(self) -> list[Episode]:
        """The episodes the agent acted in itself (random in round 0, MPC after), in order; not an initial dataset's."""
        return [e for e in self.episodes if is_own(e)]

    # -- the run folder ---------------------------------------------------------------------------------

    def _open_folder(self) -> None:
        assert self.folder is not None
        record = {"agent": self.config.to_dict(), "init_dataset": self.init_dataset, "control_dt": self.control_dt}
        if self.init_model is not None:  # only where given, so the folders of earlier runs still resume
            record["init_model"] = self.init_model
        saved = self.folder.open(record, learns_value=self.config.value is not None)
        self.episodes, self.rounds = saved.episodes, saved.rounds
        # Every kept episode the agent ran counts, those of an interrupted round too.
        self.num_timesteps = sum(len(e) for e in self.own_episodes())
        if saved.value_path is not None:
            self.value = load_value(saved.value_path)
        if saved.model_path is not None:
            self._set_model(load_model(saved.model_path, self.device)[0])

    def _write_state(self) -> None:
        assert self.folder is not None
        dataset = DatasetInfo(self.spec.name, self.env.envs[0], self.control_dt, self.config.to_dict())
        self.folder.write_state(self.rounds, self.num_timesteps, self.episodes, dataset)

    # -- internals ---------------------------------------------------------------------------------------

    def _set_model(self, model: DynamicsEnsemble) -> None:
        self.model = model.to(self.device).eval()
        # The agent's own predict plans in the last MPC round's way, seeded from the run's seed.
        self.policy = self._mpc(len(self.rounds) + 1, derive_seed(self.config.seed, _PLANNER_STREAM, 2**20))

    def _model_meta(self) -> dict[str, Any]:
        return {
            "task": self.spec.name,
            "observation_layout": self.spec.layout.sizes(),
            "data_dt": self.control_dt,
            "action_substeps": self._action_substeps(),
        }

    def _action_substeps(self) -> int:
        assert self.config.model is not None
        k = multiple_of(self.config.model.dt, self.control_dt)
        assert k is not None
        return k

    def _check_steps(self) -> None:
        assert self.config.model is not None and self.config.planner is not None
        if multiple_of(self.config.model.dt, self.control_dt) is None:
            raise ValueError(
                f"the model's dt {self.config.model.dt} s is not a whole multiple of the environment's control step "
                f"{self.control_dt} s; set AgentConfig.control_dt or ModelConfig.dt so that it is"
            )

    def _setup_learn(self, total_timesteps: int, callback: Any, tb_log_name: str, progress_bar: bool) -> Any:
        from stable_baselines3.common.callbacks import BaseCallback, CallbackList, ConvertCallback

        if not getattr(self, "_custom_logger", False):
            from stable_baselines3.common.logger import configure

            tensorboard = self.tensorboard_log
            if tensorboard is None and self.folder is not None:
                tensorboard = str(self.folder.tensorboard)
            formats = (["stdout"] if self.verbose >= 1 else []) + (["tensorboard"] if tensorboard else [])
            self._logger = configure(str(Path(tensorboard) / tb_log_name) if tensorboard else None, formats)
        callbacks: list[BaseCallback] = []
        if isinstance(callback, BaseCallback):
            callbacks.append(callback)
        elif isinstance(callback, Sequence):
            callbacks.extend(callback)
        elif callable(callback):
            callbacks.append(ConvertCallback(callback))
        elif callback is not None:
            raise TypeError(
                f"callback must be an SB3 BaseCallback, a list of them or a function, got {type(callback).__name__}"
            )
        if progress_bar:
            from mbrl_gym.data.callbacks import TqdmProgress

            callbacks.append(TqdmProgress(total_timesteps, f"{self.spec.name} agent"))
        merged = CallbackList(callbacks)
        merged.init_callback(self)  # type: ignore[arg-type]  # duck-typed: the surface of an SB3 algorithm
        return merged

    def _log_round(self, row: dict[str, Any], dump: bool) -> None:
        log = self.logger
        scores = [s for s in row["task_scores"] if s is not None]
        if scores:
            log.record("rollout/task_score", float(np.mean(scores)))
        if row["replan_time_s"]:
            log.record("mpc/replan_time_s", float(np.median(row["replan_time_s"])))
        if row["reward_discrepancy"]:
            log.record("mpc/reward_discrepancy", float(np.mean(row["reward_discrepancy"])))
        log.record("model/trajectory_mse", row["model_trajectory_mse"])
        if row.get("newest_trajectory_mse") is not None:
            log.record("model/newest_episodes_trajectory_mse", row["newest_trajectory_mse"])
        log.record("model/one_step_mse", row["model_one_step_mse"])
        if "value_td_error_rms" in row:
            log.record("value/td_error_rms", row["value_td_error_rms"])
            log.record("value/max", row["value_max"])
        log.record("model/updates", row["model_updates"])
        log.record("data/transitions", row["transitions"])
        log.record("time/round", row["round"])
        log.record("time/train_s", row["train_s"])
        if dump:
            log.dump(step=self.num_timesteps)

    def __repr__(self) -> str:
        return f"MPCAgent({self.spec.name}, {len(self.episodes)} episodes, {len(self.rounds)} rounds trained)"


def _vec_env(env: Any, task: str | None, config: AgentConfig | None) -> tuple[Any, Any]:
    """``(DummyVecEnv of one env, its DMCEnv)`` from a task name, a Gymnasium env or a one-env VecEnv."""
    from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv

    from mbrl_gym.envs.dmc_env import DMCEnv

    if isinstance(env, str):
        spec = get_task_spec(env)
        resolved = (config or AgentConfig(task=spec.name)).resolved()
        assert resolved.planner is not None
        kwargs: dict[str, Any] = {}
        control_dt = resolved.control_dt or resolved.planner.replan_interval_s
        if control_dt is not None:
            kwargs["control_timestep"] = control_dt
        if resolved.time_limit_s is not None:
            kwargs["time_limit_s"] = resolved.time_limit_s
        made = gym.make(spec.env_id, **kwargs)
        venv = DummyVecEnv([lambda: made])
    elif isinstance(env, VecEnv):
        if env.num_envs != 1 or not isinstance(env, DummyVecEnv):
            raise ValueError(f"MPCAgent acts in one environment: give a gym env or a DummyVecEnv of one, got {env}")
        venv = env
    elif isinstance(env, gym.Env):
        single = env
        venv = DummyVecEnv([lambda: single])
    else:
        raise TypeError(f"env must be a task name, a Gymnasium env or a DummyVecEnv, got {type(env).__name__}")
    base = venv.envs[0].unwrapped
    if not isinstance(base, DMCEnv):
        raise TypeError(f"MPCAgent needs an mbrl_gym suite environment, got {type(base).__name__} under the wrappers")
    return venv, base


def _trajectories(episodes: Sequence[Episode], dt: float) -> Trajectories:
    return Trajectories(
        [e.observations.astype(np.float32) for e in episodes], [e.actions.astype(np.float32) for e in episodes], dt
    )
