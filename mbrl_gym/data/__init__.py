"""The multi-snapshot dataset: SB3 callbacks, collection into Minari, and a loader for model training.

- ``SnapshotCallback``, ``TransitionLogger``: SB3 callbacks (policy snapshots; every transition).
- ``collect`` with a ``CollectConfig`` (``Collector(config, out).run()``, whose steps a subclass can
  override): train, snapshot, roll out, write one Minari dataset (``mbrl-gym collect``), resumable.
- ``load_episodes`` -> ``EpisodeDataset``: split, filter by snapshot, transitions and
  sub-trajectory windows, optionally subsampled to a coarser model step.
"""

from mbrl_gym.data.callbacks import (
    SnapshotCallback,
    SnapshotInfo,
    TqdmProgress,
    TransitionLogger,
    episodes_from_transitions,
    save_model_atomic,
)
from mbrl_gym.data.collection import Collector, CollectResult, collect
from mbrl_gym.data.collection_plan import CollectionPlan, plan_collection
from mbrl_gym.data.collection_state import CollectionState, collection_dataset_path
from mbrl_gym.data.config import CollectConfig
from mbrl_gym.data.episode import Episode
from mbrl_gym.data.loader import DatasetInfo, EpisodeDataset, load_episodes, split_episodes
from mbrl_gym.data.minari_io import open_minari, write_dataset
from mbrl_gym.data.rollout import record_episode
from mbrl_gym.data.schedule import snapshot_schedule
from mbrl_gym.data.summary import percentiles, snapshot_summary
from mbrl_gym.data.windows import Transitions, Windows, WindowSet
from mbrl_gym.data.wrappers import EpisodeSeeds, RecordSimState, derive_seed

__all__ = [
    "CollectConfig",
    "CollectResult",
    "CollectionPlan",
    "CollectionState",
    "Collector",
    "DatasetInfo",
    "Episode",
    "EpisodeDataset",
    "EpisodeSeeds",
    "RecordSimState",
    "SnapshotCallback",
    "SnapshotInfo",
    "TqdmProgress",
    "TransitionLogger",
    "Transitions",
    "WindowSet",
    "Windows",
    "collect",
    "collection_dataset_path",
    "derive_seed",
    "episodes_from_transitions",
    "load_episodes",
    "open_minari",
    "percentiles",
    "plan_collection",
    "record_episode",
    "save_model_atomic",
    "snapshot_schedule",
    "snapshot_summary",
    "split_episodes",
    "write_dataset",
]
