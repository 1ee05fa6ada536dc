"""The multi-snapshot dataset: train an SB3 agent, snapshot it, roll each snapshot out, write one Minari dataset.

A collection folder (``--out``) holds::

    config.json                the CollectConfig (a rerun with another config is refused)
    progress.json              what is finished: snapshots, checkpoint, dataset (written last, atomically)
    snapshots/snapshot_<i>.zip each snapshot, loadable with the algorithm's ``load``
    checkpoint/                replay buffer and RNG/env state of the last snapshot, to resume training
    episodes/snapshot_<i>/episode_<j>.npz   one file per recorded rollout episode
    tensorboard/               SB3's training logs and the per-snapshot rollout scores
    minari/<dataset_id>/       the dataset (MINARI_DATASETS_PATH=<out>/minari finds it by id)
    summary.json, summary.png  per-snapshot score summary

Every file is written to a temporary name and renamed, so a kill at any point leaves finished work
intact; a rerun with the same config resumes from the last finished snapshot (training) or episode
(rollouts). Training always restarts from the checkpoint of the previous snapshot, interrupted or not,
so an interrupted and resumed run writes the same dataset as an uninterrupted one.
"""

from __future__ import annotations

import contextlib
import copy
import os
import pickle
import random
import shutil
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback, CallbackList
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv

from mbrl_gym.common.device import resolve_device
from mbrl_gym.common.io import atomic_write_bytes, atomic_write_json, make_out_dir
from mbrl_gym.common.versions import library_versions, machine_record
from mbrl_gym.data.agents import (
    algorithm_class,
    default_hyperparams,
    describe_hyperparams,
    is_off_policy,
    make_action_noise,
)
from mbrl_gym.data.callbacks import TqdmProgress, TransitionLogger, episodes_from_transitions, save_model_atomic
from mbrl_gym.data.callbacks import training_return as _training_return
from mbrl_gym.data.config import CollectConfig
from mbrl_gym.data.episode import Episode
from mbrl_gym.data.loader import split_episodes
from mbrl_gym.data.minari_io import dataset_path, replace_dir, write_dataset
from mbrl_gym.data.rollout import record_episode
from mbrl_gym.data.schedule import check_snapshot_steps, snapshot_schedule
from mbrl_gym.data.summary import format_summary, plot_summary, snapshot_summary
from mbrl_gym.data.wrappers import EpisodeSeeds, RecordSimState, derive_seed
from mbrl_gym.envs.task_spec import env_id as make_env_id

FORMAT_VERSION = 1
# Purposes in derive_seed(seed, purpose, ...): training envs use 0 (EpisodeSeeds), rollouts these.
_ROLLOUT_RESET, _ROLLOUT_ACTIONS = 1, 2


@dataclass(frozen=True)
class CollectionPlan:
    """What a config resolves to on its environment.

    Attributes:
        env_id, env_kwargs: ``gym.make`` arguments.
        episode_steps: control steps per episode.
        control_dt, physics_dt: seconds per control step and per physics step.
        granularity: timesteps between points where a snapshot can fall.
        total_timesteps: the training budget after rounding to ``granularity``.
        snapshot_steps: the snapshots' timesteps.
        device: the agent's torch device, resolved (``"cpu"``, ``"cuda"``, ``"cuda:1"``).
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


@dataclass
class CollectResult:
    """A finished collection.

    Attributes:
        out_dir: the collection folder.
        dataset_id: the Minari id.
        dataset_path: the dataset's folder (holds ``data/``).
        snapshots: per snapshot: index, timestep, mean training return and score, wall time.
        summary: per snapshot: rollout score mean/p20/p80/min/max (env reward and dm_control's).
        wall_s: seconds spent training, rolling out, and in all: the work kept, summed over resumed runs (a
            killed run's unfinished snapshot or episode is redone and counted once).
    """

    out_dir: Path
    dataset_id: str
    dataset_path: Path
    snapshots: list[dict[str, Any]]
    summary: list[dict[str, Any]]
    wall_s: dict[str, float]


def plan_collection(config: CollectConfig) -> CollectionPlan:
    """Resolve a config: the env's timing, the snapshot timesteps, the device (clear errors where they do not fit)."""
    _check_hyperparams(config)
    device = str(resolve_device(config.device, "CollectConfig.device"))
    env_id = make_env_id(*config.task.split("-", 1))
    kwargs = config.env_kwargs()
    env = gym.make(env_id, **kwargs)  # ValueError for a bad control step or time limit
    try:
        base = env.unwrapped
        episode_steps = base.max_episode_steps
        control_dt, physics_dt = base.control_dt, base.physics_dt
    finally:
        env.close()
    if episode_steps is None:
        raise ValueError(f"{config.task} has no time limit; give time_limit_s so episodes end")
    if is_off_policy(config.algo):
        # Snapshots (and the checkpoints training resumes from) fall between whole training episodes.
        granularity, unit = episode_steps * config.n_envs, f"one training episode ({episode_steps} steps)"
    else:
        n_steps = int(config.hyperparams.get("n_steps", _default_arg(config.algo, "n_steps")))
        granularity, unit = n_steps * config.n_envs, f"one rollout ({n_steps} steps)"
    if config.n_envs > 1:
        unit += f" x {config.n_envs} envs"
    if config.snapshot_steps is not None:
        steps = check_snapshot_steps(config.snapshot_steps, granularity)
        total = steps[-1]
    else:
        total = (config.total_timesteps // granularity) * granularity
        if total == 0:
            raise ValueError(
                f"total_timesteps={config.total_timesteps} is shorter than {unit}, the least training between snapshots"
            )
        try:
            steps = snapshot_schedule(total, config.n_snapshots, config.first_snapshot, granularity)
        except ValueError as error:
            raise ValueError(f"{error} (snapshots fall every {unit})") from None
    return CollectionPlan(
        env_id=env_id,
        env_kwargs=kwargs,
        episode_steps=int(episode_steps),
        control_dt=float(control_dt),
        physics_dt=float(physics_dt),
        granularity=int(granularity),
        total_timesteps=int(total),
        snapshot_steps=tuple(int(s) for s in steps),
        device=device,
    )


def collect(
    config: CollectConfig,
    out_dir: str | Path,
    *,
    progress: bool = True,
    callback: BaseCallback | None = None,
    log: Any = print,
) -> CollectResult:
    """Run (or resume) a collection into ``out_dir`` and return where its dataset is.

    The config is checked in full (``plan_collection``) before ``out_dir`` is created, so a refused
    one leaves nothing behind; an ``out_dir`` that is a file or may not be written is refused too.

    Args:
        config: what to collect.
        out_dir: the collection folder (created; a rerun resumes it).
        progress: tqdm bars for training and rollouts.
        callback: an extra SB3 callback for every training ``learn`` call (e.g. an ``EvalCallback``).
        log: where one-line messages go (None for silence).
    """
    log = log or (lambda *_: None)
    plan = plan_collection(config)
    # Absolute: Minari's size accounting joins relative paths twice.
    paths = _Paths(make_out_dir(Path(out_dir).expanduser().resolve(), "collection folder"))
    with _exclusive(paths.root):
        _check_config(config, paths)
        if plan.total_timesteps != config.total_timesteps:
            log(f"training for {plan.total_timesteps} timesteps ({config.total_timesteps} rounded to whole episodes)")
        state = _read_progress(paths)
        _train(config, plan, paths, state, progress, callback, log)
        _roll_out(config, plan, paths, state, progress)
        rows = _episode_rows(config, paths)
        if not state.get("dataset_path"):
            _write_datasets(config, plan, paths, state)
        summary = snapshot_summary(rows)
        atomic_write_json(paths.root / "summary.json", {"task": config.task, "algo": config.algo, "snapshots": summary})
        title = f"{config.task}, {config.algo.upper()} snapshots"
        plot_summary(summary, paths.root / "summary.png", title)
        _log_summary_to_tensorboard(paths, summary)
        log(format_summary(summary, f"{title}: normalised score of {config.episodes_per_snapshot} episodes each"))
        wall = _wall(state, rows)
        log(
            f"dataset {config.resolved_dataset_id}: {paths.root / state['dataset_path']} "
            f"(training {wall['training']:.0f} s, rollouts {wall['rollouts']:.0f} s)"
        )
        return CollectResult(
            out_dir=paths.root,
            dataset_id=config.resolved_dataset_id,
            dataset_path=paths.root / state["dataset_path"],
            snapshots=state["snapshots"],
            summary=summary,
            wall_s=wall,
        )


# -- training ---------------------------------------------------------------------------------------------


def _train(config, plan, paths, state, progress, callback, log) -> None:
    cls = algorithm_class(config.algo)
    n = len(plan.snapshot_steps)
    for index in range(len(state["snapshots"]), n):
        started = time.perf_counter()
        model, env, seeders = _restore(config, plan, paths, state, cls)
        target = plan.snapshot_steps[index]
        logger = TransitionLogger() if config.log_transitions else None
        callbacks: list[BaseCallback] = []
        if progress:
            callbacks.append(
                TqdmProgress(plan.total_timesteps, f"training {config.algo.upper()} (snapshot {index + 1}/{n})")
            )
        if logger is not None:
            callbacks.append(logger)
        if callback is not None:
            callbacks.append(callback)
        model.learn(
            target - model.num_timesteps,
            callback=CallbackList(callbacks),
            tb_log_name=config.algo.upper(),
            reset_num_timesteps=index == 0,
        )
        if model.num_timesteps != target:
            raise RuntimeError(f"training stopped at timestep {model.num_timesteps}, not at the snapshot's {target}")
        snapshot = f"snapshots/snapshot_{index}.zip"
        save_model_atomic(model, paths.root / snapshot)
        checkpoint = {"state": f"checkpoint/state_{index}.pkl"}
        if is_off_policy(config.algo):
            checkpoint["replay_buffer"] = f"checkpoint/replay_buffer_{index}.pkl"
            atomic_write_bytes(paths.root / checkpoint["replay_buffer"], pickle.dumps(model.replay_buffer))
        atomic_write_bytes(paths.root / checkpoint["state"], pickle.dumps(_rng_state(model, seeders)))
        if logger is not None:
            logger.save_npz(paths.root / f"training_stream/segment_{index}.npz")
        mean_return, mean_score, n_episodes = _training_return(model, config.return_window)
        if index == 0:
            state["hyperparameters"] = describe_hyperparams(model)
        state["snapshots"].append(
            {
                "index": index,
                "timestep": int(model.num_timesteps),
                "mean_return": mean_return,
                "mean_score": mean_score,
                "n_episodes": n_episodes,
                "path": snapshot,
                "wall_s": time.perf_counter() - started,
            }
        )
        previous = state.get("checkpoint")
        state["checkpoint"] = checkpoint
        _write_progress(paths, state)  # the commit point of this snapshot
        for file in (previous or {}).values():
            (paths.root / file).unlink(missing_ok=True)
        env.close()
        log(
            f"snapshot {index} at timestep {model.num_timesteps}: mean training score {mean_score:.1f} "
            f"(last {n_episodes} episodes)"
        )


def _restore(config, plan, paths, state, cls) -> tuple[BaseAlgorithm, DummyVecEnv, list[EpisodeSeeds]]:
    """The model and env to train the next snapshot from: fresh, or the last snapshot's checkpoint."""
    saved = None
    if state["snapshots"]:
        saved = _read_pickle(paths.root / state["checkpoint"]["state"], paths)
    env, seeders = _train_env(config, plan, saved["next_episodes"] if saved else [0] * config.n_envs)
    tensorboard = str(paths.root / "tensorboard")
    if saved is None:
        # A deep copy: SB3 edits policy_kwargs in place (adds use_sde), which would change the config.
        hyperparams = {**default_hyperparams(config.algo, plan.total_timesteps), **copy.deepcopy(config.hyperparams)}
        noise = make_action_noise(config.algo, config.action_noise_sigma, env.action_space.shape[0])
        if noise is not None:
            hyperparams.setdefault("action_noise", noise)
        model = cls(
            "MlpPolicy",
            env,
            seed=config.seed,
            device=plan.device,
            tensorboard_log=tensorboard,
            verbose=0,
            **hyperparams,
        )
        return model, env, seeders
    last = state["snapshots"][-1]
    model = _load_snapshot(
        cls, paths.root / last["path"], paths, env=env, device=plan.device, tensorboard_log=tensorboard
    )
    if "replay_buffer" in state["checkpoint"]:
        model.replay_buffer = _read_pickle(paths.root / state["checkpoint"]["replay_buffer"], paths)
        model.replay_buffer.device = model.device
    # load() reseeds the global generators with the model's seed; put back where training was.
    import torch

    random.setstate(saved["python"])
    np.random.set_state(saved["numpy"])  # noqa: NPY002  (SB3 samples replay batches from the global one)
    torch.set_rng_state(saved["torch"])
    model.action_space.np_random.bit_generator.state = saved["action_space"]
    return model, env, seeders


def _train_env(config, plan, next_episodes: list[int]) -> tuple[DummyVecEnv, list[EpisodeSeeds]]:
    seeders: list[EpisodeSeeds] = []

    def make(index: int):
        def build() -> gym.Env:
            env = EpisodeSeeds(gym.make(plan.env_id, **plan.env_kwargs), config.seed, index, next_episodes[index])
            seeders.append(env)
            if config.log_transitions:
                env = RecordSimState(env)
            return Monitor(env)

        return build

    vec = DummyVecEnv([make(i) for i in range(config.n_envs)])
    return vec, seeders


def _rng_state(model: BaseAlgorithm, seeders: list[EpisodeSeeds]) -> dict[str, Any]:
    import torch

    return {
        "python": random.getstate(),
        "numpy": np.random.get_state(),  # noqa: NPY002  (SB3 draws from the legacy global generator)
        "torch": torch.get_rng_state(),
        "action_space": model.action_space.np_random.bit_generator.state,
        "next_episodes": [s.next_episode for s in seeders],
    }


def _check_hyperparams(config: CollectConfig) -> None:
    import inspect

    cls = algorithm_class(config.algo)
    ours = {"self", "policy", "env", "seed", "device", "tensorboard_log", "verbose", "_init_setup_model"}
    known = set(inspect.signature(cls.__init__).parameters) - ours
    unknown = sorted(set(config.hyperparams) - known)
    if unknown:
        raise ValueError(f"{cls.__name__} has no hyperparameter(s) {unknown}; it takes {sorted(known)}")


def _default_arg(algo: str, name: str) -> Any:
    import inspect

    return inspect.signature(algorithm_class(algo).__init__).parameters[name].default


# -- rollouts ---------------------------------------------------------------------------------------------


def _roll_out(config, plan, paths, state, progress) -> None:
    todo = [
        (i, j)
        for i in range(len(plan.snapshot_steps))
        for j in range(config.episodes_per_snapshot)
        if not paths.episode(i, j).exists()
    ]
    if not todo:
        return
    cls = algorithm_class(config.algo)
    env = gym.make(plan.env_id, **plan.env_kwargs)
    bar = None
    if progress:
        from tqdm.auto import tqdm

        total = len(plan.snapshot_steps) * config.episodes_per_snapshot
        bar = tqdm(total=total, initial=total - len(todo), desc="rollouts", unit="episode", dynamic_ncols=True)
    noise = config.action_noise_sigma if config.algo == "td3" and not config.deterministic_rollouts else 0.0
    model, loaded = None, None
    try:
        for i, j in todo:
            snapshot = state["snapshots"][i]
            if loaded != i:
                model, loaded = _load_snapshot(cls, paths.root / snapshot["path"], paths, device=plan.device), i
            episode = record_episode(
                model,
                env,
                seed=derive_seed(config.seed, _ROLLOUT_RESET, i, j),
                deterministic=config.deterministic_rollouts,
                action_seed=derive_seed(config.seed, _ROLLOUT_ACTIONS, i, j),
                action_noise=noise,
            )
            episode.id = i * config.episodes_per_snapshot + j
            episode.snapshot, episode.snapshot_step = i, int(snapshot["timestep"])
            steps = len(episode) + 1
            episode.infos["snapshot"] = np.full(steps, i, dtype=np.int64)
            episode.infos["snapshot_step"] = np.full(steps, snapshot["timestep"], dtype=np.int64)
            atomic_write_bytes(paths.episode(i, j), episode.to_npz_bytes())
            if bar is not None:
                bar.update(1)
                bar.set_postfix(snapshot=i, score=f"{episode.metadata.get('score', float('nan')):.0f}")
    finally:
        if bar is not None:
            bar.close()
        env.close()


def _episode_rows(config, paths) -> list[dict[str, Any]]:
    rows = []
    for i in range(config.n_snapshots):
        for j in range(config.episodes_per_snapshot):
            episode = Episode.from_npz(paths.episode(i, j))
            rows.append(
                {
                    "snapshot": i,
                    "snapshot_step": episode.snapshot_step,
                    "score": episode.metadata["score"],
                    "task_score": episode.metadata["task_score"],
                    "wall_s": episode.metadata.get("wall_s", 0.0),
                }
            )
    return rows


# -- the datasets ---------------------------------------------------------------------------------------


def _write_datasets(config, plan, paths, state) -> None:
    """Build the Minari dataset(s) from the episode files in a temporary root, then rename it into place."""
    tmp = paths.root / ".minari-tmp"
    if tmp.exists():
        shutil.rmtree(tmp)
    ids = [
        i * config.episodes_per_snapshot + j
        for i in range(config.n_snapshots)
        for j in range(config.episodes_per_snapshot)
    ]
    groups = [i // config.episodes_per_snapshot for i in ids]
    train, test = split_episodes(ids, groups, config.test_fraction, config.seed)
    metadata = _metadata(config, plan, state)
    metadata["split"] = {"seed": config.seed, "test_fraction": config.test_fraction, "train": train, "test": test}
    env = gym.make(plan.env_id, **plan.env_kwargs)
    try:
        rows = _episode_rows(config, paths)
        metadata["wall_s"] = _wall(state, rows)
        write_dataset(
            config.resolved_dataset_id,
            (
                [Episode.from_npz(paths.episode(i, j)) for j in range(config.episodes_per_snapshot)]
                for i in range(config.n_snapshots)
            ),
            env,
            tmp,
            metadata,
            algorithm_name=f"SB3-{config.algo.upper()}",
            description=(
                f"{config.task}: {config.episodes_per_snapshot} episodes from each of {config.n_snapshots} snapshots "
                f"of an SB3 {config.algo.upper()} agent during training (mbrl_gym collect)"
            ),
            ref_max_score=float(plan.episode_steps),
        )
        if config.log_transitions:
            _write_training_stream(config, plan, paths, state, env, tmp, metadata)
    finally:
        env.close()
    replace_dir(tmp, paths.root / "minari")
    state["dataset_path"] = str(dataset_path("minari", config.resolved_dataset_id))
    _write_progress(paths, state)


def _write_training_stream(config, plan, paths, state, env, root, metadata) -> None:
    stream_id = config.resolved_dataset_id.rsplit("-v", 1)
    stream_id = f"{stream_id[0]}-training-v{stream_id[1]}"
    batches = []
    for index in range(len(state["snapshots"])):
        with np.load(paths.root / f"training_stream/segment_{index}.npz") as data:
            episodes = episodes_from_transitions({k: data[k] for k in data.files})
        for episode in episodes:
            episode.metadata["segment"] = index
        batches.append(episodes)
    meta = {**metadata, "kind": "training_stream", "split": None}
    write_dataset(
        stream_id,
        (b for b in batches if b),
        env,
        root,
        meta,
        algorithm_name=f"SB3-{config.algo.upper()}",
        description=f"{config.task}: every transition of the SB3 {config.algo.upper()} agent's training run",
        ref_max_score=float(plan.episode_steps),
    )
    state["training_stream_path"] = str(dataset_path("minari", stream_id))


def _metadata(config: CollectConfig, plan: CollectionPlan, state: dict[str, Any]) -> dict[str, Any]:
    import mbrl_gym
    from mbrl_gym.envs.dmc_env import FULL_PHYSICS

    env = gym.make(plan.env_id, **plan.env_kwargs)
    try:
        base = env.unwrapped
        import mujoco

        full_size = mujoco.mj_stateSize(base.model, FULL_PHYSICS)
        state_info = {
            "size": base.state_size,
            "layout": "mjSTATE_FULLPHYSICS (time, qpos, qvel, act, ...) then qacc_warmstart (nv); DMCEnv.set_state",
            "full_physics_size": int(full_size),
            "nv": int(base.model.nv),
        }
        spec = base.spec_task
        layout = {key: [sl.start, sl.stop] for key, sl in spec.layout.items()}
        reward = base.reward_kind
        env_spec = env.spec.to_json()
    finally:
        env.close()
    return {
        "format_version": FORMAT_VERSION,
        "kind": "snapshots",
        "mbrl_gym_version": mbrl_gym.__version__,
        "task": config.task,
        "env_id": plan.env_id,
        "env_kwargs": plan.env_kwargs,
        "env_spec": env_spec,
        "control_dt": plan.control_dt,
        "physics_dt": plan.physics_dt,
        "n_substeps": round(plan.control_dt / plan.physics_dt),
        "episode_steps": plan.episode_steps,
        "time_limit_s": plan.episode_steps * plan.control_dt,
        "reward": reward,
        "obs_dim": spec.obs_dim,
        "action_dim": spec.action_dim,
        "observation_layout": layout,
        "state": state_info,
        "algo": config.algo,
        "hyperparameters": state.get("hyperparameters", {}),
        "seeds": {
            "seed": config.seed,
            "training_env_resets": "derive_seed(seed, 0, env_index, episode_index)",
            "rollout_resets": "derive_seed(seed, 1, snapshot, episode)",
            "rollout_actions": "derive_seed(seed, 2, snapshot, episode) seeds torch (and TD3's noise)",
        },
        "snapshots": state["snapshots"],
        "snapshot_steps": list(plan.snapshot_steps),
        "total_timesteps": plan.total_timesteps,
        "episodes_per_snapshot": config.episodes_per_snapshot,
        "deterministic_rollouts": config.deterministic_rollouts,
        "infos": {
            "state": "[T+1, state_size] float64 simulator state at each observation",
            "dense_reward": "[T] the task's batched reward of each step",
            "task_reward": "[T] dm_control's reward of each step",
            "snapshot": "[T+1] index of the snapshot that acted",
            "snapshot_step": "[T+1] training timesteps of that snapshot",
        },
        "versions": library_versions(),
        "machine": machine_record(),
        "collect_config": config.to_dict(),
    }


def _log_summary_to_tensorboard(paths, summary) -> None:
    from torch.utils.tensorboard import SummaryWriter

    writer = SummaryWriter(str(paths.root / "tensorboard" / "snapshots"))
    try:
        for s in summary:
            for key in ("mean", "p20", "p80", "max"):
                writer.add_scalar(f"snapshots/score_{key}", s["score"][key], s["timestep"])
            writer.add_scalar("snapshots/task_score_mean", s["task_score"]["mean"], s["timestep"])
    finally:
        writer.close()


def _wall(state, rows) -> dict[str, float]:
    training = float(sum(s.get("wall_s", 0.0) for s in state["snapshots"]))
    rollouts = float(sum(r["wall_s"] for r in rows))
    return {"training": training, "rollouts": rollouts, "total": training + rollouts}


# -- the folder -----------------------------------------------------------------------------------------


class _Paths:
    def __init__(self, root: Path):
        self.root = root
        self.config = root / "config.json"
        self.progress = root / "progress.json"

    def episode(self, snapshot: int, episode: int) -> Path:
        return self.root / "episodes" / f"snapshot_{snapshot}" / f"episode_{episode:04d}.npz"


def _check_config(config: CollectConfig, paths: _Paths) -> None:
    import json

    current = config.comparable()
    if paths.config.exists():
        try:
            saved = json.loads(paths.config.read_text())
        except json.JSONDecodeError as error:
            raise ValueError(f"{paths.config} is corrupt ({error}); delete the folder to start again") from None
        if saved != current:
            diff = [
                f"{k}: {saved.get(k)!r} -> {current.get(k)!r}"
                for k in sorted(set(saved) | set(current))
                if saved.get(k) != current.get(k)
            ]
            raise ValueError(
                f"{paths.root} holds a collection with another config ({'; '.join(diff)}); "
                "use another --out folder or delete this one"
            )
        return
    config.save(paths.config)


def _corrupt(path: Path, error: BaseException, paths: _Paths) -> ValueError:
    reason = " ".join(str(error).split()) or "empty or truncated"
    return ValueError(
        f"{path} is corrupt ({type(error).__name__}: {reason}); delete {paths.root} to start the collection over"
    )


def _read_pickle(path: Path, paths: _Paths) -> Any:
    """A checkpoint file of this collection, or a one-line error naming it (a truncated copy of the folder)."""
    try:
        with open(path, "rb") as handle:
            return pickle.load(handle)
    except FileNotFoundError:
        raise ValueError(f"{path} is missing; delete {paths.root} to start the collection over") from None
    except Exception as error:  # noqa: BLE001  (unpickling raises many kinds; all mean a bad file)
        raise _corrupt(path, error, paths) from None


def _load_snapshot(cls: type[BaseAlgorithm], path: Path, paths: _Paths, **kwargs: Any) -> BaseAlgorithm:
    """A snapshot of this collection, loaded with ``cls.load``, or a one-line error naming the file."""
    if not path.exists():
        raise ValueError(f"{path} is missing; delete {paths.root} to start the collection over")
    try:
        return cls.load(path, **kwargs)
    except Exception as error:  # noqa: BLE001  (a bad zip, a torch or pickle error inside it)
        raise _corrupt(path, error, paths) from None


def _read_progress(paths: _Paths) -> dict[str, Any]:
    import json

    if not paths.progress.exists():
        return {"format_version": FORMAT_VERSION, "snapshots": [], "checkpoint": None, "dataset_path": None}
    try:
        return json.loads(paths.progress.read_text())
    except json.JSONDecodeError as error:
        raise ValueError(f"{paths.progress} is corrupt ({error}); delete the folder to start again") from None


def _write_progress(paths: _Paths, state: dict[str, Any]) -> None:
    atomic_write_json(paths.progress, state)


@contextlib.contextmanager
def _exclusive(root: Path) -> Iterator[None]:
    """One collection process per folder: a lock file holding the owner's pid (stale ones are taken over)."""
    lock = root / ".lock"
    for _ in range(2):
        try:
            fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
        except FileExistsError:
            try:
                pid = int(lock.read_text().strip() or 0)
            except (OSError, ValueError):
                pid = 0
            if pid and pid != os.getpid() and _alive(pid):
                raise ValueError(f"{root} is in use by another collect process (pid {pid})") from None
            lock.unlink(missing_ok=True)
            continue
        with os.fdopen(fd, "w") as handle:
            handle.write(str(os.getpid()))
        break
    else:
        raise ValueError(f"could not lock {root} ({lock} keeps reappearing)")
    try:
        yield
    finally:
        lock.unlink(missing_ok=True)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True
