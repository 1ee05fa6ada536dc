"""What a collection folder has finished, as its ``progress.json`` records it, and where its dataset is.

``progress.json`` is the commit point of a collection: a snapshot, its checkpoint or the dataset exists
for a rerun only once this file names it, and it is written atomically after the files it names.

Light on purpose (no SB3 or torch at import): ``load_episodes`` asks ``collection_dataset_path`` where a
collection folder's dataset is rather than reading ``progress.json`` itself.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mbrl_gym.common.run_folder import RunFolder
from mbrl_gym.data.schedule import SnapshotInfo

FORMAT_VERSION = 1
PROGRESS_FILE = "progress.json"


def collection_folder(root: str | Path) -> RunFolder:
    """The ``RunFolder`` of a collection at ``root`` (its messages say "collection")."""
    return RunFolder(root, "collection")


def episode_file(folder: RunFolder, snapshot: int, episode: int) -> Path:
    """Where rollout ``episode`` of snapshot ``snapshot`` is recorded (an ``Episode`` ``.npz``)."""
    return folder.path("episodes", f"snapshot_{snapshot}", f"episode_{episode:04d}.npz")


@dataclass(frozen=True)
class CollectedSnapshot(SnapshotInfo):
    """A snapshot of a collection: ``SnapshotInfo`` with ``path`` relative to the collection folder.

    Attributes:
        wall_s: seconds spent training from the previous snapshot's checkpoint to this snapshot.
    """

    wall_s: float


@dataclass(frozen=True)
class Checkpoint:
    """The files training resumes from, relative to the collection folder.

    Attributes:
        state: the pickled generator states and each training env's next episode index.
        replay_buffer: the pickled replay buffer (off-policy algorithms), else None.
    """

    state: str
    replay_buffer: str | None = None

    def files(self) -> list[str]:
        return [self.state] + ([self.replay_buffer] if self.replay_buffer else [])

    def to_dict(self) -> dict[str, str]:
        return {"state": self.state, **({"replay_buffer": self.replay_buffer} if self.replay_buffer else {})}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Checkpoint:
        if not isinstance(data, dict) or "state" not in data or set(data) - {"state", "replay_buffer"}:
            raise ValueError(f"a checkpoint record has the fields state and replay_buffer, got {data!r}")
        return cls(str(data["state"]), data.get("replay_buffer"))


@dataclass
class CollectionState:
    """What a collection has finished (``progress.json``).

    Attributes:
        snapshots: the snapshots trained so far, in order.
        checkpoint: the files training towards the next snapshot restarts from (the last snapshot's);
            None before the first snapshot.
        dataset_path: the rollout dataset's folder relative to the collection folder, once written.
        hyperparameters: the agent's resolved hyperparameters (``describe_hyperparams``), recorded with
            the first snapshot.
        training_stream_path: the training-stream dataset's folder (``log_transitions``), once written.
        snapshots_from: the collection folder whose trained snapshots this one took instead of training
            (``Collector(snapshots_from=...)``), None where it trained its own.
        format_version: the layout of this record.
    """

    snapshots: list[CollectedSnapshot] = field(default_factory=list)
    checkpoint: Checkpoint | None = None
    dataset_path: str | None = None
    hyperparameters: dict[str, Any] | None = None
    training_stream_path: str | None = None
    snapshots_from: str | None = None
    format_version: int = FORMAT_VERSION

    def to_dict(self) -> dict[str, Any]:
        """The JSON record; the optional keys appear once set, as they always have in ``progress.json``."""
        record: dict[str, Any] = {
            "format_version": self.format_version,
            "snapshots": [s.to_dict() for s in self.snapshots],
            "checkpoint": None if self.checkpoint is None else self.checkpoint.to_dict(),
            "dataset_path": self.dataset_path,
        }
        if self.hyperparameters is not None:
            record["hyperparameters"] = self.hyperparameters
        if self.training_stream_path is not None:
            record["training_stream_path"] = self.training_stream_path
        if self.snapshots_from is not None:
            record["snapshots_from"] = self.snapshots_from
        return record

    @classmethod
    def from_dict(cls, data: Any) -> CollectionState:
        """The state ``to_dict`` wrote (absent keys take their defaults); ``ValueError`` naming a bad field."""
        if not isinstance(data, dict):
            raise ValueError(f"a collection's progress record is a JSON object, got {type(data).__name__}")
        version = data.get("format_version", FORMAT_VERSION)
        if version != FORMAT_VERSION:
            raise ValueError(f"format_version {version!r}; this mbrl_gym reads format {FORMAT_VERSION}")
        checkpoint = data.get("checkpoint")
        return cls(
            snapshots=[CollectedSnapshot.from_dict(s) for s in data.get("snapshots") or []],
            checkpoint=None if checkpoint is None else Checkpoint.from_dict(checkpoint),
            dataset_path=data.get("dataset_path"),
            hyperparameters=data.get("hyperparameters"),
            training_stream_path=data.get("training_stream_path"),
            snapshots_from=data.get("snapshots_from"),
        )

    @classmethod
    def read(cls, folder: RunFolder) -> CollectionState:
        """The folder's state, a fresh one where it has none yet.

        Raises:
            ValueError: ``progress.json`` is not valid JSON or not a collection's record; names the file
                and says to start the collection over.
        """
        data = folder.read_json(PROGRESS_FILE)
        if data is None:
            return cls()
        try:
            return cls.from_dict(data)
        except (TypeError, ValueError) as error:
            raise folder.corrupt(folder.path(PROGRESS_FILE), str(error)) from None

    def write(self, folder: RunFolder) -> None:
        """Commit this state to ``progress.json`` (atomically: a kill leaves the old record or the new one)."""
        folder.write_json(PROGRESS_FILE, self.to_dict())


def collection_dataset_path(folder: str | Path) -> Path | None:
    """The folder of a collection's dataset (it holds ``data/``); None where ``folder`` is no collection.

    Args:
        folder: a folder that may be a ``collect`` output folder (one holding ``progress.json``).

    Raises:
        ValueError: the collection has not finished writing its dataset (rerun collect), or its
            ``progress.json`` is corrupt.
    """
    root = Path(folder)
    if not (root / PROGRESS_FILE).is_file():
        return None
    state = CollectionState.read(collection_folder(root))
    if not state.dataset_path:
        raise ValueError(f"{root} is a collection that has not finished writing its dataset; rerun collect")
    return root / state.dataset_path


def collection_config(folder: str | Path) -> dict[str, Any] | None:
    """The config a collection folder was started with (``CollectConfig.to_dict`` form), None where there is none.

    ``CollectConfig.from_dict`` of it resumes that collection (``collect`` returns at once where it finished).

    Raises:
        ValueError: the recorded config is corrupt; names the file and the remedy.
    """
    return collection_folder(folder).saved_config()
