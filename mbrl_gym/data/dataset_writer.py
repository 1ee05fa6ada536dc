"""A collection's Minari datasets: the rollout episodes (and the training stream) with mbrl_gym's metadata.

Both are built from the files the collection has kept (episode ``.npz`` files, training-stream segments)
in a temporary Minari root that is renamed into place, so a kill while writing leaves no half dataset.
"""

from __future__ import annotations

import dataclasses
import shutil
from typing import Any, cast

import gymnasium as gym
import numpy as np

from mbrl_gym.common.run_folder import RunFolder
from mbrl_gym.common.versions import library_versions, machine_record
from mbrl_gym.data.callbacks import episodes_from_transitions
from mbrl_gym.data.collection_plan import CollectionPlan
from mbrl_gym.data.collection_state import FORMAT_VERSION, CollectionState, episode_file
from mbrl_gym.data.config import CollectConfig
from mbrl_gym.data.episode import Episode
from mbrl_gym.data.loader import split_episodes
from mbrl_gym.data.minari_io import dataset_path, replace_dir, write_dataset
from mbrl_gym.envs.dmc_env import FULL_PHYSICS, DMCEnv

_MINARI_ROOT = "minari"


def episode_rows(config: CollectConfig, folder: RunFolder) -> list[dict[str, Any]]:
    """Per rollout episode: its snapshot and the snapshot's timestep, its scores and wall time.

    These are ``snapshot_summary``'s rows, read from the episode files.
    """
    rows = []
    for i in range(config.n_snapshots):
        for j in range(config.episodes_per_snapshot):
            episode = Episode.from_npz(episode_file(folder, i, j))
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


def wall_times(state: CollectionState, rows: list[dict[str, Any]]) -> dict[str, float]:
    """Seconds spent training, rolling out, and in all: the work kept, summed over resumed runs."""
    training = float(sum(s.wall_s for s in state.snapshots))
    rollouts = float(sum(r["wall_s"] for r in rows))
    return {"training": training, "rollouts": rollouts, "total": training + rollouts}


def write_collection_datasets(
    config: CollectConfig, plan: CollectionPlan, folder: RunFolder, state: CollectionState, env: gym.Env
) -> None:
    """Build the Minari dataset(s) from the episode files in a temporary root, then rename it into place.

    Args:
        config: the collection's config.
        plan: what it resolves to.
        folder: the collection folder; the datasets go to ``minari/`` in it.
        state: what is finished (all snapshots); its ``dataset_path`` (and ``training_stream_path``) are
            set here, for the caller to commit.
        env: an environment of the task (its spec and spaces go into the datasets).
    """
    tmp = folder.path(".minari-tmp")
    if tmp.exists():
        shutil.rmtree(tmp)
    per_snapshot = config.episodes_per_snapshot
    ids = [i * per_snapshot + j for i in range(config.n_snapshots) for j in range(per_snapshot)]
    train, test = split_episodes(ids, [i // per_snapshot for i in ids], config.test_fraction, config.seed)
    metadata = collection_metadata(config, plan, state, env)
    metadata["split"] = {"seed": config.seed, "test_fraction": config.test_fraction, "train": train, "test": test}
    metadata["wall_s"] = wall_times(state, episode_rows(config, folder))
    algo = config.algo.upper()
    write_dataset(
        config.resolved_dataset_id,
        (
            [Episode.from_npz(episode_file(folder, i, j)) for j in range(per_snapshot)]
            for i in range(config.n_snapshots)
        ),
        env,
        tmp,
        metadata,
        algorithm_name=f"SB3-{algo}",
        description=(
            f"{config.task}: {per_snapshot} episodes from each of {config.n_snapshots} snapshots "
            f"of an SB3 {algo} agent during training (mbrl_gym collect)"
        ),
        ref_max_score=float(plan.episode_steps),
    )
    if config.log_transitions:
        stream_id = _write_training_stream(config, plan, folder, state, env, metadata)
        state.training_stream_path = str(dataset_path(_MINARI_ROOT, stream_id))
    replace_dir(tmp, folder.path(_MINARI_ROOT))
    state.dataset_path = str(dataset_path(_MINARI_ROOT, config.resolved_dataset_id))


def _write_training_stream(
    config: CollectConfig,
    plan: CollectionPlan,
    folder: RunFolder,
    state: CollectionState,
    env: gym.Env,
    metadata: dict[str, Any],
) -> str:
    stem, version = config.resolved_dataset_id.rsplit("-v", 1)
    stream_id = f"{stem}-training-v{version}"
    batches = []
    for index in range(len(state.snapshots)):
        with np.load(folder.path("training_stream", f"segment_{index}.npz")) as data:
            episodes = episodes_from_transitions({k: data[k] for k in data.files})
        for episode in episodes:
            episode.metadata["segment"] = index
        batches.append(episodes)
    write_dataset(
        stream_id,
        (b for b in batches if b),
        env,
        folder.path(".minari-tmp"),
        {**metadata, "kind": "training_stream", "split": None},
        algorithm_name=f"SB3-{config.algo.upper()}",
        description=f"{config.task}: every transition of the SB3 {config.algo.upper()} agent's training run",
        ref_max_score=float(plan.episode_steps),
    )
    return stream_id


def collection_metadata(
    config: CollectConfig, plan: CollectionPlan, state: CollectionState, env: gym.Env
) -> dict[str, Any]:
    """mbrl_gym's metadata block of a collection's dataset (docs/data.md lists the keys)."""
    import mujoco

    import mbrl_gym

    base = cast(DMCEnv, env.unwrapped)
    spec = base.spec_task
    assert env.spec is not None  # made with gym.make
    return {
        "format_version": FORMAT_VERSION,
        "kind": "snapshots",
        "mbrl_gym_version": mbrl_gym.__version__,
        "task": config.task,
        "env_id": plan.env_id,
        "env_kwargs": plan.env_kwargs,
        "env_spec": env.spec.to_json(),
        "control_dt": plan.control_dt,
        "physics_dt": plan.physics_dt,
        "n_substeps": round(plan.control_dt / plan.physics_dt),
        "episode_steps": plan.episode_steps,
        "time_limit_s": plan.episode_steps * plan.control_dt,
        "reward": base.reward_kind,
        "obs_dim": spec.obs_dim,
        "action_dim": spec.action_dim,
        "observation_layout": {key: [sl.start, sl.stop] for key, sl in spec.layout.items()},
        "state": {
            "size": base.state_size,
            "layout": "mjSTATE_FULLPHYSICS (time, qpos, qvel, act, ...) then qacc_warmstart (nv); DMCEnv.set_state",
            "full_physics_size": int(mujoco.mj_stateSize(base.model, FULL_PHYSICS)),
            "nv": int(base.model.nv),
        },
        "algo": config.algo,
        "hyperparameters": state.hyperparameters or {},
        "seeds": {
            "seed": config.seed,
            "training_env_resets": "derive_seed(seed, 0, env_index, episode_index)",
            "rollout_resets": "derive_seed(seed, 1, snapshot, episode)",
            "rollout_actions": "derive_seed(seed, 2, snapshot, episode) seeds torch (and TD3's noise)",
        },
        "snapshots": [s.to_dict() for s in state.snapshots],
        "snapshot_steps": list(plan.snapshot_steps),
        "total_timesteps": plan.total_timesteps,
        # The agent decides every action_repeat control steps (training and rollouts); every step is recorded.
        "action_repeat": plan.action_repeat,
        "agent_dt": plan.action_repeat * plan.control_dt,
        "snapshot_decisions": list(plan.snapshot_decisions),
        "episodes_per_snapshot": config.episodes_per_snapshot,
        "deterministic_rollouts": config.deterministic_rollouts,
        # What the rollouts added to the snapshots' actions (the recorded actions include it).
        "rollout_noise": dataclasses.asdict(config.rollout_noise()),
        "snapshots_from": state.snapshots_from,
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
