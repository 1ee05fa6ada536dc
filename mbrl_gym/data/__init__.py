"""The multi-snapshot dataset: SB3 callbacks, collection into Minari, and a loader for model training.

- ``SnapshotCallback``, ``TransitionLogger``: SB3 callbacks (policy snapshots; every transition).
- ``collect`` with a ``CollectConfig`` (``Collector(config, out).run()``, whose steps a subclass can
  override): train, snapshot, roll out, write one Minari dataset (``mbrl-gym collect``), resumable.
- ``load_episodes`` -> ``EpisodeDataset``: split, filter by snapshot, transitions and
  sub-trajectory windows, optionally subsampled to a coarser model step.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

# Names load on first use, so ``load_episodes`` and the windows stay light: the collection's names
# pull in Stable-Baselines3 and torch, which a model or a loader alone does not need.
_EXPORTS = {
    "ActionRepeat": "mbrl_gym.data.wrappers",
    "CollectConfig": "mbrl_gym.data.config",
    "CollectResult": "mbrl_gym.data.collection",
    "CollectionPlan": "mbrl_gym.data.collection_plan",
    "CollectionState": "mbrl_gym.data.collection_state",
    "Collector": "mbrl_gym.data.collection",
    "DatasetInfo": "mbrl_gym.data.loader",
    "Episode": "mbrl_gym.data.episode",
    "EpisodeRecorder": "mbrl_gym.data.episode",
    "EpisodeDataset": "mbrl_gym.data.loader",
    "EpisodeSeeds": "mbrl_gym.data.wrappers",
    "RecordSimState": "mbrl_gym.data.wrappers",
    "SnapshotCallback": "mbrl_gym.data.callbacks",
    "SnapshotInfo": "mbrl_gym.data.callbacks",
    "TqdmProgress": "mbrl_gym.data.callbacks",
    "TransitionLogger": "mbrl_gym.data.callbacks",
    "Transitions": "mbrl_gym.data.windows",
    "WindowSet": "mbrl_gym.data.windows",
    "Windows": "mbrl_gym.data.windows",
    "collect": "mbrl_gym.data.collection",
    "collection_config": "mbrl_gym.data.collection_state",
    "collection_dataset_path": "mbrl_gym.data.collection_state",
    "derive_seed": "mbrl_gym.data.wrappers",
    "episodes_from_transitions": "mbrl_gym.data.callbacks",
    "load_episodes": "mbrl_gym.data.loader",
    "open_minari": "mbrl_gym.data.minari_io",
    "percentiles": "mbrl_gym.data.summary",
    "plan_collection": "mbrl_gym.data.collection_plan",
    "record_episode": "mbrl_gym.data.rollout",
    "CorrelatedNoise": "mbrl_gym.data.rollout",
    "save_model_atomic": "mbrl_gym.data.callbacks",
    "snapshot_schedule": "mbrl_gym.data.schedule",
    "snapshot_summary": "mbrl_gym.data.summary",
    "split_episodes": "mbrl_gym.data.loader",
    "write_dataset": "mbrl_gym.data.minari_io",
}

if TYPE_CHECKING:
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
    from mbrl_gym.data.collection_state import CollectionState, collection_config, collection_dataset_path
    from mbrl_gym.data.config import CollectConfig
    from mbrl_gym.data.episode import Episode
    from mbrl_gym.data.loader import DatasetInfo, EpisodeDataset, load_episodes, split_episodes
    from mbrl_gym.data.minari_io import open_minari, write_dataset
    from mbrl_gym.data.rollout import CorrelatedNoise, record_episode
    from mbrl_gym.data.schedule import snapshot_schedule
    from mbrl_gym.data.summary import percentiles, snapshot_summary
    from mbrl_gym.data.windows import Transitions, Windows, WindowSet
    from mbrl_gym.data.wrappers import ActionRepeat, EpisodeSeeds, RecordSimState, derive_seed


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'mbrl_gym.data' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))


__all__ = [
    "ActionRepeat",
    "CollectConfig",
    "CollectResult",
    "CollectionPlan",
    "CollectionState",
    "Collector",
    "CorrelatedNoise",
    "DatasetInfo",
    "Episode",
    "EpisodeRecorder",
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
    "collection_config",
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
