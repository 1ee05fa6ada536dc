"""Training a collection's agent in stretches that resume exactly: envs, a new or restored model, checkpoints.

A stretch trains from one snapshot to the next. Its start is always a checkpoint (the model with its
optimisers in the snapshot zip, the replay buffer, the global Python/NumPy/torch generators, the action
space's generator and each training env's next episode index), so an interrupted and resumed run trains
exactly as an uninterrupted one.
"""

from __future__ import annotations

import copy
import pickle
import random
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.vec_env import DummyVecEnv

from mbrl_gym.common.io import atomic_write_bytes
from mbrl_gym.common.run_folder import RunFolder
from mbrl_gym.data.agents import algorithm_class, default_hyperparams, make_action_noise
from mbrl_gym.data.collection_plan import CollectionPlan
from mbrl_gym.data.collection_state import Checkpoint, CollectionState
from mbrl_gym.data.config import CollectConfig
from mbrl_gym.data.wrappers import ActionRepeat, EpisodeSeeds, RecordSimState


@dataclass
class TrainingStretch:
    """The model and envs one stretch of training runs on.

    Attributes:
        model: the agent, fresh or restored from the last checkpoint.
        env: its training envs (a ``DummyVecEnv``; close it when the stretch is done).
        seeders: each env's ``EpisodeSeeds``, whose episode counters the next checkpoint stores.
    """

    model: BaseAlgorithm
    env: DummyVecEnv
    seeders: list[EpisodeSeeds]


def start_stretch(
    config: CollectConfig, plan: CollectionPlan, folder: RunFolder, state: CollectionState
) -> TrainingStretch:
    """The model and envs to train the next snapshot from: fresh, or the last snapshot's checkpoint.

    Args:
        config: the collection's config.
        plan: what it resolves to.
        folder: the collection folder (checkpoints and snapshots are read from it).
        state: what is finished; its last snapshot and checkpoint are the start.

    Raises:
        ValueError: a checkpoint file or the snapshot is missing or corrupt (names it, says to start over).
    """
    saved = None
    if state.snapshots:
        if state.checkpoint is None:
            raise folder.corrupt(folder.path("progress.json"), "snapshots without a checkpoint")
        saved = read_pickle(folder, state.checkpoint.state)
    env, seeders = training_envs(config, plan, saved["next_episodes"] if saved else [0] * config.n_envs)
    tensorboard = str(folder.path("tensorboard"))
    cls = algorithm_class(config.algo)
    if saved is None:
        # A deep copy: SB3 edits policy_kwargs in place (adds use_sde), which would change the config.
        hyperparams = {**default_hyperparams(config.algo, plan.total_decisions), **copy.deepcopy(config.hyperparams)}
        assert env.action_space.shape is not None  # a Box: DMCEnv's action space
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
        return TrainingStretch(model, env, seeders)
    model = load_snapshot(
        cls, folder, state.snapshots[-1].path, env=env, device=plan.device, tensorboard_log=tensorboard
    )
    assert state.checkpoint is not None
    if state.checkpoint.replay_buffer is not None and isinstance(model, OffPolicyAlgorithm):
        model.replay_buffer = read_pickle(folder, state.checkpoint.replay_buffer)
        model.replay_buffer.device = model.device
    _restore_generators(model, saved)
    return TrainingStretch(model, env, seeders)


def training_envs(
    config: CollectConfig, plan: CollectionPlan, next_episodes: list[int]
) -> tuple[DummyVecEnv, list[EpisodeSeeds]]:
    """``config.n_envs`` training envs, each reseeding its resets from its next episode index on.

    With ``config.action_repeat`` > 1 each env holds the agent's actions (``ActionRepeat``).
    """
    seeders: list[EpisodeSeeds] = []

    def make(index: int):
        def build() -> gym.Env:
            seeded = EpisodeSeeds(plan.make_env(), config.seed, index, next_episodes[index])
            seeders.append(seeded)
            monitored = Monitor(RecordSimState(seeded) if config.log_transitions else seeded)
            if config.action_repeat == 1:
                return monitored
            # Outside the Monitor, which so counts control steps: training scores stay per control step.
            return ActionRepeat(monitored, config.action_repeat, record_steps=config.log_transitions)

        return build

    vec = DummyVecEnv([make(i) for i in range(config.n_envs)])
    return vec, seeders


def save_checkpoint(stretch: TrainingStretch, folder: RunFolder, index: int) -> Checkpoint:
    """Write what training towards snapshot ``index + 1`` restarts from (the model is the snapshot zip)."""
    state, replay_buffer = f"checkpoint/state_{index}.pkl", None
    model = stretch.model
    if isinstance(model, OffPolicyAlgorithm):
        replay_buffer = f"checkpoint/replay_buffer_{index}.pkl"
        atomic_write_bytes(folder.path(replay_buffer), pickle.dumps(model.replay_buffer))
    atomic_write_bytes(folder.path(state), pickle.dumps(_generator_states(stretch)))
    return Checkpoint(state, replay_buffer)


def read_pickle(folder: RunFolder, relative: str) -> Any:
    """A checkpoint file of this collection, or a one-line error naming it (a truncated copy of the folder)."""
    path = folder.path(relative)
    try:
        with open(path, "rb") as handle:
            return pickle.load(handle)
    except FileNotFoundError:
        raise folder.missing(path) from None
    except Exception as error:  # noqa: BLE001  (unpickling raises many kinds; all mean a bad file)
        raise folder.corrupt(path, error) from None


def load_snapshot(cls: type[BaseAlgorithm], folder: RunFolder, relative: str | Path, **kwargs: Any) -> BaseAlgorithm:
    """A snapshot of this collection, loaded with ``cls.load``, or a one-line error naming the file."""
    path = folder.path(str(relative))
    if not path.exists():
        raise folder.missing(path)
    try:
        return cls.load(path, **kwargs)
    except Exception as error:  # noqa: BLE001  (a bad zip, a torch or pickle error inside it)
        raise folder.corrupt(path, error) from None


def _generator_states(stretch: TrainingStretch) -> dict[str, Any]:
    import torch

    return {
        "python": random.getstate(),
        "numpy": np.random.get_state(),  # noqa: NPY002  (SB3 draws from the legacy global generator)
        "torch": torch.get_rng_state(),
        "action_space": stretch.model.action_space.np_random.bit_generator.state,
        "next_episodes": [s.next_episode for s in stretch.seeders],
    }


def _restore_generators(model: BaseAlgorithm, saved: dict[str, Any]) -> None:
    # load() reseeds the global generators with the model's seed; put them back where training was.
    import torch

    random.setstate(saved["python"])
    np.random.set_state(saved["numpy"])  # noqa: NPY002  (SB3 samples replay batches from the global one)
    torch.set_rng_state(saved["torch"])
    model.action_space.np_random.bit_generator.state = saved["action_space"]
