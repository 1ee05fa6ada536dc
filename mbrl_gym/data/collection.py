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

The parts: ``collection_plan`` (what a config resolves to), ``collection_state`` (``progress.json``),
``training`` (resumable training stretches), ``dataset_writer`` (the Minari datasets); ``Collector``
here runs them in order.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.callbacks import BaseCallback, CallbackList

from mbrl_gym.common.io import atomic_write_bytes
from mbrl_gym.common.run_folder import comparable
from mbrl_gym.data.agents import algorithm_class, describe_hyperparams
from mbrl_gym.data.callbacks import TqdmProgress, TransitionLogger, save_model_atomic, training_return
from mbrl_gym.data.collection_plan import CollectionPlan, plan_collection, resolve_collection
from mbrl_gym.data.collection_state import (
    Checkpoint,
    CollectedSnapshot,
    CollectionState,
    collection_folder,
    episode_file,
)
from mbrl_gym.data.config import CollectConfig
from mbrl_gym.data.dataset_writer import episode_rows, wall_times, write_collection_datasets
from mbrl_gym.data.episode import Episode
from mbrl_gym.data.rollout import Predictor, record_episode
from mbrl_gym.data.summary import format_summary, plot_summary, snapshot_summary
from mbrl_gym.data.training import load_snapshot, save_checkpoint, start_stretch
from mbrl_gym.data.wrappers import derive_seed

# Purposes in derive_seed(seed, purpose, ...): training envs use 0 (EpisodeSeeds), rollouts these.
_ROLLOUT_RESET, _ROLLOUT_ACTIONS = 1, 2

__all__ = ["CollectResult", "CollectionPlan", "Collector", "collect", "plan_collection"]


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


class Collector:
    """Runs (or resumes) one collection into a folder.

    ``run`` is a template, as SB3's ``BaseCallback.on_step`` is for ``_on_step``: it holds the folder's
    lock, checks the config against the folder's, and calls these hooks for the work not finished yet:

    - ``_train_to(index)``: train from the previous snapshot's checkpoint to snapshot ``index`` and commit
      it (once per snapshot still to train).
    - ``_roll_out(index, episodes)``: record those rollout episodes of snapshot ``index`` (its
      ``_policy(index)`` acting, each episode from ``_record``), once per snapshot with episodes missing.
    - ``_write_datasets()``: build the Minari dataset(s) from the episode files and commit them.
    - ``_summarise()``: the per-snapshot summary (files, TensorBoard, the log) and the ``CollectResult``.

    A subclass overrides a hook to change one step and calls ``super()`` for the rest; e.g. ``_policy``
    to roll the snapshots out with another policy. What a hook finishes must be written atomically and
    committed through ``self.state`` for a resumed run to skip it.

    The config is checked in full (``plan_collection``) at construction, before ``out_dir`` is created,
    so a refused one leaves nothing behind; an ``out_dir`` that is a file or may not be written is
    refused by ``run``.

    Args:
        config: what to collect.
        out_dir: the collection folder (created; a rerun resumes it).
        progress: tqdm bars for training and rollouts.
        callback: an extra SB3 callback for every training ``learn`` call (e.g. an ``EvalCallback``).
        log: where one-line messages go (None for silence).
        snapshots_from: a finished collection folder whose trained snapshots this one rolls out instead of
            training its own: the same agent's snapshots, rolled out otherwise (more episodes, noise, mean
            actions). Its config must match ``config`` in everything but the rollouts' settings
            (``ROLLOUT_FIELDS``). The snapshots are copied, so each folder stands alone.
    """

    def __init__(
        self,
        config: CollectConfig,
        out_dir: str | Path,
        *,
        progress: bool = True,
        callback: BaseCallback | None = None,
        log: Callable[[str], Any] | None = print,
        snapshots_from: str | Path | None = None,
    ):
        if snapshots_from is not None and config.log_transitions:
            raise ValueError(
                "log_transitions records the agent's training, which a collection taking its snapshots from "
                f"{snapshots_from} does not run; drop log_transitions (the source's training stream is its own)"
            )
        self.config = config
        self.plan, env = resolve_collection(config)
        self._env: gym.Env | None = env  # the one env of the task for rollouts and dataset metadata
        # Absolute: Minari's size accounting joins relative paths twice.
        self.folder = collection_folder(Path(out_dir).expanduser().resolve())
        self.progress = progress
        self.callback = callback
        self.log: Callable[[str], Any] = log or (lambda *_: None)
        self.state = CollectionState()
        self.snapshots_from = None if snapshots_from is None else Path(snapshots_from).expanduser().resolve()
        self._bar: Any = None

    @property
    def env(self) -> gym.Env:
        """An environment of the task (the one the plan was read from), made again after ``close``."""
        if self._env is None:
            self._env = self.plan.make_env()
        return self._env

    def close(self) -> None:
        """Close the environment (``run`` does at its end)."""
        if self._env is not None:
            self._env.close()
            self._env = None

    # -- the template ----------------------------------------------------------------------------

    def run(self) -> CollectResult:
        """Train, roll out and write what the folder does not hold yet; the finished collection.

        Raises:
            ValueError: the folder holds a collection with another config (names the fields that
                differ), another live process is collecting into it, or one of its files is corrupt.
        """
        config, plan = self.config, self.plan
        try:
            with self.folder.lock():
                self.folder.claim(config.comparable(), compared=_compared)
                if plan.total_timesteps != config.total_timesteps:
                    self.log(
                        f"training for {plan.total_timesteps} timesteps "
                        f"({config.total_timesteps} rounded to whole episodes)"
                    )
                self.state = CollectionState.read(self.folder)
                if self.snapshots_from is not None and not self.state.snapshots:
                    self._adopt_snapshots(self.snapshots_from)
                for index in range(len(self.state.snapshots), len(plan.snapshot_steps)):
                    self._train_to(index)
                self._roll_out_missing()
                if not self.state.dataset_path:
                    self._write_datasets()
                return self._summarise()
        finally:
            self.close()

    # -- training ----------------------------------------------------------------------------------

    def _train_to(self, index: int) -> CollectedSnapshot:
        """Train from the last checkpoint to snapshot ``index``, save it with its checkpoint, commit it."""
        config = self.config
        started = time.perf_counter()
        stretch = start_stretch(config, self.plan, self.folder, self.state)
        try:
            # SB3 counts the agent's decisions; snapshots are placed in control steps (equal without repeats).
            model, target = stretch.model, self.plan.snapshot_decisions[index]
            logger = TransitionLogger() if config.log_transitions else None
            model.learn(
                target - model.num_timesteps,
                callback=self._training_callbacks(index, logger),
                tb_log_name=config.algo.upper(),
                reset_num_timesteps=index == 0,
            )
            if model.num_timesteps != target:
                raise RuntimeError(
                    f"training stopped at decision {model.num_timesteps}, not at the snapshot's {target}"
                )
            path = f"snapshots/snapshot_{index}.zip"
            save_model_atomic(model, self.folder.path(path))
            checkpoint = save_checkpoint(stretch, self.folder, index)
            if logger is not None:
                logger.save_npz(self.folder.path("training_stream", f"segment_{index}.npz"))
            if index == 0:
                self.state.hyperparameters = describe_hyperparams(model)
            mean_return, mean_score, n_episodes = training_return(model, config.return_window)
            snapshot = CollectedSnapshot(
                index=index,
                timestep=self.plan.snapshot_steps[index],
                mean_return=mean_return,
                mean_score=mean_score,
                n_episodes=n_episodes,
                path=path,
                wall_s=time.perf_counter() - started,
            )
            self._commit_snapshot(snapshot, checkpoint)
        finally:
            stretch.env.close()
        self.log(
            f"snapshot {index} at timestep {snapshot.timestep}: mean training score {mean_score:.1f} "
            f"(last {n_episodes} episodes)"
        )
        return snapshot

    def _training_callbacks(self, index: int, logger: TransitionLogger | None) -> CallbackList:
        callbacks: list[BaseCallback] = []
        if self.progress:
            n = len(self.plan.snapshot_steps)
            label = f"training {self.config.algo.upper()} (snapshot {index + 1}/{n})"
            callbacks.append(TqdmProgress(self.plan.total_decisions, label))
        if logger is not None:
            callbacks.append(logger)
        if self.callback is not None:
            callbacks.append(self.callback)
        return CallbackList(callbacks)

    def _adopt_snapshots(self, root: Path) -> None:
        """Copy the trained snapshots of the finished collection at ``root`` and commit them as this one's."""
        source = collection_folder(root)
        recorded = source.saved_config()
        if recorded is None:
            raise ValueError(f"snapshots_from: {root} holds no collection (no config.json); give a collect folder")
        mine, theirs = _training_part(self.config.comparable()), _training_part(_compared(recorded))
        differ = [
            f"{k}: {theirs.get(k)!r} -> {mine.get(k)!r}" for k in sorted(mine | theirs) if mine.get(k) != theirs.get(k)
        ]
        if differ:
            raise ValueError(
                f"snapshots_from: {root} trained its agent with another config ({', '.join(differ)}); only the "
                f"rollouts' settings may differ ({', '.join(sorted(ROLLOUT_FIELDS))})"
            )
        state = CollectionState.read(source)
        needed = len(self.plan.snapshot_steps)
        if len(state.snapshots) < needed:
            raise ValueError(
                f"snapshots_from: {root} has trained {len(state.snapshots)} of its {needed} snapshots; "
                "finish it first (rerun its collect command)"
            )
        for snapshot in state.snapshots:
            atomic_write_bytes(self.folder.path(snapshot.path), source.path(snapshot.path).read_bytes())
        self.state.snapshots = list(state.snapshots)
        self.state.hyperparameters = state.hyperparameters
        self.state.snapshots_from = str(root)
        self.state.write(self.folder)  # the commit point: a rerun rolls these out and never trains
        self.log(f"took the {needed} trained snapshots of {root} (no training)")

    def _commit_snapshot(self, snapshot: CollectedSnapshot, checkpoint: Checkpoint) -> None:
        """Record the snapshot and its checkpoint in ``progress.json``, then drop the previous checkpoint."""
        previous = self.state.checkpoint
        self.state.snapshots.append(snapshot)
        self.state.checkpoint = checkpoint
        self.state.write(self.folder)  # the commit point of this snapshot
        for file in previous.files() if previous is not None else []:
            self.folder.path(file).unlink(missing_ok=True)

    # -- rollouts ------------------------------------------------------------------------------------

    def _roll_out_missing(self) -> None:
        per_snapshot = self.config.episodes_per_snapshot
        todo = {
            i: [j for j in range(per_snapshot) if not episode_file(self.folder, i, j).exists()]
            for i in range(len(self.plan.snapshot_steps))
        }
        missing = sum(len(episodes) for episodes in todo.values())
        if not missing:
            return
        if self.progress:
            from tqdm.auto import tqdm

            total = len(todo) * per_snapshot
            self._bar = tqdm(total=total, initial=total - missing, desc="rollouts", unit="episode", dynamic_ncols=True)
        try:
            for index, episodes in todo.items():
                if episodes:
                    self._roll_out(index, episodes)
        finally:
            if self._bar is not None:
                self._bar.close()
                self._bar = None

    def _roll_out(self, index: int, episodes: Sequence[int]) -> None:
        """Record rollout ``episodes`` (indices within the snapshot) of snapshot ``index``, one file each."""
        policy = self._policy(index)
        for j in episodes:
            episode = self._record(policy, index, j)
            atomic_write_bytes(episode_file(self.folder, index, j), episode.to_npz_bytes())
            if self._bar is not None:
                self._bar.update(1)
                self._bar.set_postfix(snapshot=index, score=f"{episode.metadata.get('score', float('nan')):.0f}")

    def _policy(self, index: int) -> Predictor:
        """The policy that acts in snapshot ``index``'s rollouts: the snapshot, loaded."""
        cls = algorithm_class(self.config.algo)
        return load_snapshot(cls, self.folder, self.state.snapshots[index].path, device=self.plan.device)

    def _record(self, policy: Predictor, index: int, episode_index: int) -> Episode:
        """Rollout episode ``episode_index`` of snapshot ``index``, seeded from them, labelled with the snapshot."""
        config = self.config
        episode = record_episode(
            policy,
            self.env,
            seed=derive_seed(config.seed, _ROLLOUT_RESET, index, episode_index),
            deterministic=config.deterministic_rollouts,
            action_seed=derive_seed(config.seed, _ROLLOUT_ACTIONS, index, episode_index),
            action_noise=config.rollout_noise(),
            action_repeat=config.action_repeat,
        )
        timestep = self.state.snapshots[index].timestep
        episode.id = index * config.episodes_per_snapshot + episode_index
        episode.snapshot, episode.snapshot_step = index, timestep
        steps = len(episode) + 1
        episode.infos["snapshot"] = np.full(steps, index, dtype=np.int64)
        episode.infos["snapshot_step"] = np.full(steps, timestep, dtype=np.int64)
        return episode

    # -- the dataset and the summary ---------------------------------------------------------------

    def _write_datasets(self) -> None:
        """Build the Minari dataset(s) from the episode files and commit them."""
        write_collection_datasets(self.config, self.plan, self.folder, self.state, self.env)
        self.state.write(self.folder)

    def _summarise(self) -> CollectResult:
        """Write ``summary.json``/``summary.png`` and TensorBoard's per-snapshot scores; the result."""
        config = self.config
        assert self.state.dataset_path is not None  # run() writes the dataset first
        rows = episode_rows(config, self.folder)
        summary = snapshot_summary(rows)
        self.folder.write_json("summary.json", {"task": config.task, "algo": config.algo, "snapshots": summary})
        title = f"{config.task}, {config.algo.upper()} snapshots"
        plot_summary(summary, self.folder.path("summary.png"), title)
        self._log_summary_to_tensorboard(summary)
        self.log(format_summary(summary, f"{title}: normalised score of {config.episodes_per_snapshot} episodes each"))
        wall = wall_times(self.state, rows)
        dataset = self.folder.path(self.state.dataset_path)
        trained = f"training {wall['training']:.0f} s"
        if self.state.snapshots_from:
            trained = f"snapshots from {self.state.snapshots_from}, trained there in {wall['training']:.0f} s"
        self.log(f"dataset {config.resolved_dataset_id}: {dataset} ({trained}, rollouts {wall['rollouts']:.0f} s)")
        return CollectResult(
            out_dir=self.folder.root,
            dataset_id=config.resolved_dataset_id,
            dataset_path=dataset,
            snapshots=[s.to_dict() for s in self.state.snapshots],
            summary=summary,
            wall_s=wall,
        )

    def _log_summary_to_tensorboard(self, summary: list[dict[str, Any]]) -> None:
        from torch.utils.tensorboard import SummaryWriter

        writer = SummaryWriter(str(self.folder.path("tensorboard", "snapshots")))
        try:
            for s in summary:
                for key in ("mean", "p20", "p80", "max"):
                    writer.add_scalar(f"snapshots/score_{key}", s["score"][key], s["timestep"])
                writer.add_scalar("snapshots/task_score_mean", s["task_score"]["mean"], s["timestep"])
        finally:
            writer.close()


# What only the rollouts read: a collection taking another's snapshots (``snapshots_from``) may differ in these.
ROLLOUT_FIELDS = frozenset(
    {
        "episodes_per_snapshot",
        "deterministic_rollouts",
        "rollout_noise_std",
        "rollout_noise_correlation_s",
        "test_fraction",
        "dataset_id",
        "log_transitions",
        "device",
    }
)


def _training_part(config: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in config.items() if k not in ROLLOUT_FIELDS}


# Fields added to CollectConfig after folders were written without them, at the value those folders meant.
_ADDED_FIELDS: dict[str, Any] = {"action_repeat": 1, "rollout_noise_std": 0.0, "rollout_noise_correlation_s": 0.0}


def _compared(record: dict[str, Any]) -> dict[str, Any]:
    """The part of a recorded config a rerun must match; folders from before a field had it at its default."""
    plain = comparable(record)
    for name, default in _ADDED_FIELDS.items():
        plain.setdefault(name, default)
    return plain


def collect(
    config: CollectConfig,
    out_dir: str | Path,
    *,
    progress: bool = True,
    callback: BaseCallback | None = None,
    log: Callable[[str], Any] | None = print,
    snapshots_from: str | Path | None = None,
) -> CollectResult:
    """Run (or resume) a collection into ``out_dir`` and return where its dataset is.

    ``Collector(config, out_dir, ...).run()``; the arguments are ``Collector``'s. The config is checked
    in full before ``out_dir`` is created, so a refused one leaves nothing behind.
    """
    return Collector(
        config, out_dir, progress=progress, callback=callback, log=log, snapshots_from=snapshots_from
    ).run()
