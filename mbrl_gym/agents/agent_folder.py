"""The run folder of an ``MPCAgent``: what it holds, how a resumed agent reads it, how a running one writes it.

One folder per agent run (``RunFolder``'s rules: its ``config.json`` is the run's identity, one process at a
time, corrupt files named with the remedy)::

    config.json                    the agent's config, the dataset and model it started from, its control step
    episodes/episode_NNNNNN.npz    every episode of its data (a given dataset's first), each written when kept
    rounds/round_NNN/model/        each round's training (``Trainer``'s folder: checkpoints, metrics, TensorBoard)
    rounds/round_NNN/value.pt      each round's terminal value, where the agent learns one
    agent_state.json               one row per finished round, the environment steps, versions and machine
    dataset/                       every episode as one Minari dataset, rebuilt whole after each round
    scores.png                     each of its own episodes' dm_control score against environment steps
    tensorboard/                   the SB3 logger's scalars

Every file is written atomically, so a run killed at any point leaves a folder the same command resumes.
"""

from __future__ import annotations

import shutil
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mbrl_gym.common.io import atomic_write_bytes
from mbrl_gym.common.run_folder import RunFolder
from mbrl_gym.common.versions import library_versions, machine_record
from mbrl_gym.data.episode import Episode

STATE_FILE = "agent_state.json"
VALUE_FILE = "value.pt"
MODEL_FILE = "model.pt"


def is_own(episode: Episode) -> bool:
    """Whether the agent acted in ``episode`` itself (a given dataset's episodes name their ``source``)."""
    return "source" not in episode.metadata


@dataclass
class SavedRun:
    """What a folder holds of an earlier run of the same agent (all empty for a new one).

    Attributes:
        episodes: every kept episode, in the order gathered.
        rounds: one row per finished training (``agent_state.json``).
        model_path: the last finished round's ``model.pt``; None before the first.
        value_path: its terminal value, where the agent learns one.
    """

    episodes: list[Episode] = field(default_factory=list)
    rounds: list[dict[str, Any]] = field(default_factory=list)
    model_path: Path | None = None
    value_path: Path | None = None


@dataclass(frozen=True)
class DatasetInfo:
    """What the folder's Minari dataset records beside the episodes.

    Attributes:
        task: the agent's task, ``"cartpole-swingup"``.
        env: the Gymnasium env the agent acts in (Minari reads its spaces and spec).
        control_dt: the environment's control step in s.
        agent: the agent's config, as ``AgentConfig.to_dict``.
    """

    task: str
    env: Any
    control_dt: float
    agent: dict[str, Any]


class AgentFolder:
    """An agent's run folder (created on first write).

    Args:
        root: the folder.
    """

    def __init__(self, root: str | Path):
        self.run = RunFolder(root, "agent run")

    @property
    def root(self) -> Path:
        return self.run.root

    def saved_config(self) -> dict[str, Any] | None:
        """The record a run wrote to ``config.json``; None where there is none."""
        return self.run.saved_config()

    def lock(self) -> Any:
        """Keep a second process out while the agent learns (``RunFolder.lock``)."""
        return self.run.lock()

    def open(self, record: dict[str, Any], learns_value: bool) -> SavedRun:
        """Claim the folder for ``record`` (refused where it holds another run) and read what it holds.

        Raises:
            ValueError: the folder holds another agent's run, an episode is missing or out of order, or a
                finished round's model (or value, with ``learns_value``) is gone; each names the file.
        """
        state = self.run.read_json(STATE_FILE)
        paths = sorted(self.run.path("episodes").glob("episode_*.npz")) if self.root.exists() else []
        self.run.claim(record, has_results=bool(state or paths), results="a run")
        saved = SavedRun(episodes=[Episode.from_npz(path) for path in paths])
        for position, episode in enumerate(saved.episodes):
            if episode.id != position:
                raise self.run.corrupt(self.episode_path(position), f"episode {position} is missing or out of order")
        if state is None:
            return saved
        saved.rounds = list(state["rounds"])
        if saved.rounds:
            last = len(saved.rounds) - 1
            saved.model_path = self.model_dir(last) / MODEL_FILE
            if not saved.model_path.exists():
                raise self.run.missing(saved.model_path)
            if learns_value:
                saved.value_path = self.value_path(last)
                if not saved.value_path.exists():
                    raise self.run.missing(saved.value_path)
        return saved

    # -- where things go ----------------------------------------------------------------------------------

    def episode_path(self, index: int) -> Path:
        return self.run.path("episodes", f"episode_{index:06d}.npz")

    def model_dir(self, round_index: int) -> Path:
        """Round ``round_index``'s training folder."""
        return self.run.path("rounds", f"round_{round_index:03d}", "model")

    def value_path(self, round_index: int) -> Path:
        return self.run.path("rounds", f"round_{round_index:03d}", VALUE_FILE)

    @property
    def tensorboard(self) -> Path:
        return self.run.path("tensorboard")

    # -- writing --------------------------------------------------------------------------------------------

    def keep(self, episode: Episode) -> None:
        """Write a kept episode (its ``id`` is its place in the agent's data)."""
        atomic_write_bytes(self.episode_path(int(episode.id or 0)), episode.to_npz_bytes())

    def write_state(
        self, rounds: list[dict[str, Any]], num_timesteps: int, episodes: Sequence[Episode], dataset: DatasetInfo
    ) -> None:
        """After a round (or a stop): the state file, the Minari dataset of every episode and the score plot."""
        self.run.write_json(
            STATE_FILE,
            {
                "rounds": rounds,
                "num_timesteps": num_timesteps,
                "versions": library_versions(),
                "machine": machine_record(),
            },
        )
        self._write_minari(episodes, dataset)
        self._plot_scores(episodes, dataset.task)

    def _write_minari(self, episodes: Sequence[Episode], dataset: DatasetInfo) -> None:
        """The agent's data as one Minari dataset (``dataset/``), rebuilt whole and swapped in by a rename."""
        from mbrl_gym.data.minari_io import replace_dir, write_dataset

        if dataset.env.spec is None:
            return  # an env not made with gym.make has no spec for Minari; the episode files hold the data
        tmp = self.run.path(".dataset-tmp")
        if tmp.exists():
            shutil.rmtree(tmp)
        write_dataset(
            f"mbrl_gym/{dataset.task}-mpc-agent-v0",
            [list(episodes)],
            dataset.env,
            tmp,
            {"kind": "mpc_agent", "task": dataset.task, "control_dt": dataset.control_dt, "agent": dataset.agent},
            algorithm_name="mbrl_gym-MPCAgent",
            description=f"{dataset.task}: every episode of an mbrl_gym MPCAgent (round 0 random or a given dataset)",
            ref_max_score=float(len(episodes[0])),
        )
        replace_dir(tmp, self.run.path("dataset"))

    def _plot_scores(self, episodes: Sequence[Episode], task: str) -> None:
        """``scores.png``: each of the agent's own episodes' dm_control score against environment steps."""
        from mbrl_gym.common.plotting import pyplot, save_figure

        acted = [e for e in episodes if is_own(e) and "task_score" in e.metadata]
        if not acted:
            return
        plt = pyplot()
        steps = np.cumsum([len(e) for e in acted])
        fig, ax = plt.subplots(figsize=(6, 3.2))
        ax.plot(steps, [e.metadata["task_score"] for e in acted], "o-")
        ax.set_xlabel("environment steps")
        ax.set_ylabel("episode score (dm_control reward)")
        ax.set_ylim(0, 1000)
        ax.set_title(f"{task}: MPCAgent")
        fig.tight_layout()
        save_figure(fig, self.run.path("scores.png"))
