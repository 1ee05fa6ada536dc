"""Load a Minari dataset (ours or any with Box spaces) for model training: split, filter, windows.

::

    from mbrl_gym.data import load_episodes

    data = load_episodes("runs/collect/cartpole-swingup-sac-seed0")   # a collect folder, path or Minari id
    data.check_compatible(env)                                        # same task and sizes, or ValueError
    train, test = data.split()                                        # the stored 80/20 split by episode
    batch = train.windows(horizon=5, subsample=2).sample(256, rng=0)  # [256, 6, obs], [256, 5, 2, act]
    last = data.filter(snapshots=[4])                                 # one snapshot's episodes
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from mbrl_gym.common.timesteps import multiple_of
from mbrl_gym.data.episode import Episode
from mbrl_gym.data.minari_io import METADATA_KEY, open_minari
from mbrl_gym.data.windows import Transitions, WindowSet, windows_to_transitions

DEFAULT_TEST_FRACTION = 0.2
DEFAULT_SPLIT_SEED = 0


@dataclass(frozen=True)
class DatasetInfo:
    """What a dataset is about.

    Attributes:
        dataset_id: its Minari id.
        path: its folder (holding ``data/``), where known.
        task: the mbrl_gym task (``cartpole-swingup``), None for datasets of other environments.
        env_id: the Gymnasium id it was collected on, where recorded.
        obs_dim, action_dim: flat sizes of observations and actions.
        control_dt: seconds per step of the data, where known.
        physics_dt: the simulator's step in seconds, where known.
        metadata: mbrl_gym's metadata block (empty for other datasets).
        minari_metadata: Minari's own metadata.
    """

    dataset_id: str
    path: Path | None
    task: str | None
    env_id: str | None
    obs_dim: int
    action_dim: int
    control_dt: float | None
    physics_dt: float | None
    metadata: dict[str, Any] = field(default_factory=dict, repr=False)
    minari_metadata: dict[str, Any] = field(default_factory=dict, repr=False)


def split_episodes(
    episode_ids: Sequence[int],
    groups: Sequence[int] | None = None,
    test_fraction: float = DEFAULT_TEST_FRACTION,
    seed: int = DEFAULT_SPLIT_SEED,
) -> tuple[list[int], list[int]]:
    """A seeded train/test split by episode, stratified by group (snapshot).

    Each group is shuffled with its own generator seeded by ``(seed, group)``, so the split of one
    snapshot's episodes does not depend on which other snapshots are present: filtering by snapshot
    and splitting commute. A group of two or more episodes puts at least one in each part.

    Args:
        episode_ids: the episodes.
        groups: a group label per episode (e.g. its snapshot), None for one group.
        test_fraction: share of each group that goes to the test part.
        seed: the split's seed.

    Returns:
        ``(train_ids, test_ids)``, each sorted.
    """
    if not 0.0 < test_fraction < 1.0:
        raise ValueError(f"test_fraction must be in (0, 1), got {test_fraction}")
    ids = np.asarray(episode_ids, dtype=np.int64)
    labels = np.zeros(len(ids), np.int64) if groups is None else np.asarray(groups, dtype=np.int64)
    train, test = [], []
    for label in np.unique(labels):
        members = np.sort(ids[labels == label])
        rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, int(label) + 1])
        members = members[rng.permutation(len(members))]
        n_test = int(round(test_fraction * len(members)))
        if len(members) >= 2:
            n_test = min(max(n_test, 1), len(members) - 1)
        test.extend(members[:n_test].tolist())
        train.extend(members[n_test:].tolist())
    return sorted(train), sorted(test)


class EpisodeDataset(Sequence[Episode]):
    """Episodes in memory, with the dataset's ``DatasetInfo`` and its stored split.

    Args:
        episodes: the episodes (their ``id`` is their index in the Minari dataset).
        info: what the dataset is about.
        stored_split: ``{"train": [...], "test": [...], "seed": ..., "test_fraction": ...}`` recorded with
            the dataset, or None.
    """

    def __init__(self, episodes: list[Episode], info: DatasetInfo, stored_split: dict[str, Any] | None = None):
        self.episodes = list(episodes)
        self.info = info
        self.stored_split = stored_split

    # -- a sequence of episodes ---------------------------------------------------------------------

    def __len__(self) -> int:
        return len(self.episodes)

    def __getitem__(self, index):  # noqa: ANN001  (int or slice, like a list)
        return self.episodes[index]

    def __iter__(self) -> Iterator[Episode]:
        return iter(self.episodes)

    def __repr__(self) -> str:
        snaps = self.snapshots
        return (
            f"EpisodeDataset({self.info.dataset_id}: {len(self)} episodes, {self.num_steps} steps, "
            f"task={self.info.task}, snapshots={snaps if snaps else 'none'})"
        )

    @property
    def episode_ids(self) -> list[int]:
        ids = []
        for episode in self.episodes:
            if episode.id is None:
                raise ValueError("an EpisodeDataset's episodes need ids (their index in the dataset); one has id None")
            ids.append(int(episode.id))
        return ids

    @property
    def num_steps(self) -> int:
        """Control steps over all episodes."""
        return sum(len(e) for e in self.episodes)

    @property
    def snapshots(self) -> list[int]:
        """The snapshot indices present (empty for data without snapshots)."""
        return sorted({e.snapshot for e in self.episodes if e.snapshot is not None})

    # -- subsets --------------------------------------------------------------------------------------

    def select(self, episode_ids: Iterable[int]) -> EpisodeDataset:
        """The episodes with these ids (in dataset order)."""
        wanted = {int(i) for i in episode_ids}
        known = set(self.episode_ids)
        missing = sorted(wanted - known)
        if missing:
            raise ValueError(f"episode ids {missing[:10]} are not in this dataset ({len(self)} episodes)")
        return EpisodeDataset([e for e in self.episodes if e.id in wanted], self.info, self.stored_split)

    def filter(self, snapshots: Iterable[int] | int | None = None) -> EpisodeDataset:
        """Only the episodes of these snapshots (the paper's single-snapshot datasets)."""
        if snapshots is None:
            return self
        wanted = {int(snapshots)} if isinstance(snapshots, (int, np.integer)) else {int(s) for s in snapshots}
        if not self.snapshots:
            raise ValueError(f"{self.info.dataset_id} records no snapshots; it cannot be filtered by snapshot")
        unknown = sorted(wanted - set(self.snapshots))
        if unknown:
            raise ValueError(f"snapshots {unknown} are not in {self.info.dataset_id}; it has {self.snapshots}")
        return EpisodeDataset([e for e in self.episodes if e.snapshot in wanted], self.info, self.stored_split)

    def split(
        self, test_fraction: float | None = None, seed: int | None = None
    ) -> tuple[EpisodeDataset, EpisodeDataset]:
        """``(train, test)`` by episode.

        Without arguments: the split stored with the dataset (mbrl_gym's collections store one), else a
        seeded 80/20 split stratified by snapshot (``split_episodes``, seed 0). With arguments: that
        split computed afresh. Subsets (filters) keep each episode's side.
        """
        stored = self.stored_split
        if test_fraction is None and seed is None and stored is not None:
            train_ids, test_ids = set(stored["train"]), set(stored["test"])
        else:
            groups = [-1 if e.snapshot is None else e.snapshot for e in self.episodes]
            train_list, test_list = split_episodes(
                self.episode_ids,
                groups,
                DEFAULT_TEST_FRACTION if test_fraction is None else test_fraction,
                DEFAULT_SPLIT_SEED if seed is None else seed,
            )
            train_ids, test_ids = set(train_list), set(test_list)
        present = self.episode_ids
        return (
            self.select([i for i in present if i in train_ids]),
            self.select([i for i in present if i in test_ids]),
        )

    # -- model-training views -----------------------------------------------------------------------

    def windows(self, horizon: int, subsample: int = 1, stride: int = 1) -> WindowSet:
        """Contiguous sub-trajectories of ``horizon`` model steps (``horizon + 1`` observations).

        Args:
            horizon: H, model steps per window (a multi-step loss's horizon; H = 1 gives transitions).
            subsample: k, control steps per model step: observations every k-th step, actions as
                ``[k, action_dim]`` blocks (see ``mbrl_gym.data.windows``).
            stride: model steps between consecutive window starts within an episode.
        """
        return WindowSet(self.episodes, horizon, subsample, stride)

    def transitions(self, subsample: int = 1) -> Transitions:
        """Every model step of every episode as one transition (``subsample`` as in ``windows``)."""
        return windows_to_transitions(self.windows(1, subsample).all())

    def model_dt(self, subsample: int = 1) -> float | None:
        """Seconds per model step at ``subsample`` (None where the data's control step is unknown)."""
        dt = self.info.control_dt
        return None if dt is None else dt * subsample

    # -- checks ---------------------------------------------------------------------------------------

    def check_compatible(
        self,
        target: Any = None,
        *,
        task: str | None = None,
        obs_dim: int | None = None,
        action_dim: int | None = None,
        control_dt: float | None = None,
    ) -> None:
        """Raise ``ValueError`` naming the mismatch if this data does not fit an env, task or model.

        Args:
            target: a Gymnasium env (an mbrl_gym one also gives its task and control step), a
                ``TaskSpec`` or a task name; fills the arguments below.
            task: the task the data must come from.
            obs_dim, action_dim: the sizes a model or env expects.
            control_dt: the step (s) of the env or model; it must be a whole multiple of the data's.
        """
        from mbrl_gym.envs.task_spec import TaskSpec, get_task_spec

        what = "the given task"
        if isinstance(target, gym.Env):
            base = target.unwrapped
            what = f"env {getattr(target.spec, 'id', type(base).__name__)}"
            spec = getattr(base, "spec_task", None)
            # Explicit arguments win; "is None", since a 0 passed in must be checked, not replaced.
            if task is None and spec is not None:
                task = spec.name
            if control_dt is None:
                control_dt = getattr(base, "control_dt", None)
            if obs_dim is None:
                obs_dim = _flat_size(target.observation_space, f"{what}'s observation space")
            if action_dim is None:
                action_dim = _flat_size(target.action_space, f"{what}'s action space")
        elif isinstance(target, (TaskSpec, str)):
            spec = get_task_spec(target) if isinstance(target, str) else target
            what = f"task {spec.name}"
            task = spec.name if task is None else task
            obs_dim = spec.obs_dim if obs_dim is None else obs_dim
            action_dim = spec.action_dim if action_dim is None else action_dim
        elif target is not None:
            raise TypeError(f"check_compatible takes an env, a TaskSpec or a task name, got {type(target).__name__}")
        name = self.info.dataset_id
        if task is not None and self.info.task is not None and task != self.info.task:
            raise ValueError(f"dataset {name} holds {self.info.task} episodes; {what} is {task}")
        if obs_dim is not None and obs_dim != self.info.obs_dim:
            raise ValueError(
                f"dataset {name} has observations of size {self.info.obs_dim}; {what} expects size {obs_dim}"
            )
        if action_dim is not None and action_dim != self.info.action_dim:
            raise ValueError(f"dataset {name} has actions of size {self.info.action_dim}; {what} expects {action_dim}")
        if control_dt is not None and self.info.control_dt is not None:
            if not (isinstance(control_dt, (int, float)) and math.isfinite(control_dt) and control_dt > 0):
                raise ValueError(f"control_dt must be a positive number of seconds, got {control_dt!r}")
            if multiple_of(control_dt, self.info.control_dt) is None:
                raise ValueError(
                    f"{what} steps every {control_dt:g} s, not a whole multiple of dataset {name}'s "
                    f"control step {self.info.control_dt:g} s"
                )


# -- loading --------------------------------------------------------------------------------------------


def load_episodes(
    source: Any, *, snapshots: Iterable[int] | int | None = None, task: str | None = None
) -> EpisodeDataset:
    """Load a Minari dataset's episodes into memory.

    Args:
        source: a ``mbrl-gym collect`` output folder, a dataset folder (holding ``data/``), its
            ``data/`` folder, a Minari dataset id (looked up under ``MINARI_DATASETS_PATH``), or a
            ``minari.MinariDataset``.
        snapshots: keep only these snapshots' episodes.
        task: if given, the dataset must come from this task (``ValueError`` otherwise).

    Raises:
        FileNotFoundError: nothing at ``source``.
        ValueError: an empty or corrupt dataset, spaces other than Box, or another task than ``task``.
    """
    dataset, path = open_minari(source)
    metadata = dataset.storage.metadata
    ours = metadata.get(METADATA_KEY) or {}
    obs_space, act_space = dataset.observation_space, dataset.action_space
    for role, space in (("observation", obs_space), ("action", act_space)):
        if not isinstance(space, gym.spaces.Box):
            raise ValueError(
                f"dataset {dataset.id}: the loader reads Box spaces only; its {role} space is {type(space).__name__}"
            )
    total = dataset.total_episodes
    if total == 0:
        raise ValueError(f"dataset {dataset.id} at {path} holds no episodes")
    info = DatasetInfo(
        dataset_id=dataset.id,
        path=path,
        task=ours.get("task") or _task_of(dataset.env_spec),
        env_id=ours.get("env_id") or getattr(dataset.env_spec, "id", None),
        obs_dim=int(np.prod(obs_space.shape)),
        action_dim=int(np.prod(act_space.shape)),
        control_dt=ours["control_dt"] if ours.get("control_dt") is not None else _control_dt_of(dataset.env_spec),
        physics_dt=ours.get("physics_dt"),
        metadata=ours,
        minari_metadata={k: v for k, v in metadata.items() if k != METADATA_KEY},
    )
    indices = list(range(total)) if dataset.episode_indices is None else [int(i) for i in dataset.episode_indices]
    try:
        raw = list(dataset.storage.get_episodes(indices))
        attrs = list(dataset.storage.get_episode_metadata(indices))
    except (OSError, KeyError, RuntimeError) as error:
        raise ValueError(f"dataset {dataset.id} at {path} is corrupt: reading its episodes failed ({error})") from None
    episodes = [_episode(r, a, info) for r, a in zip(raw, attrs, strict=True)]
    data = EpisodeDataset(episodes, info, ours.get("split"))
    if task is not None:
        data.check_compatible(task=task)
    return data.filter(snapshots)


def _episode(raw: dict[str, Any], attrs: dict[str, Any], info: DatasetInfo) -> Episode:
    steps = len(raw["rewards"])
    infos = {k: v for k, v in _flatten(raw.get("infos") or {}).items() if len(v) in (steps, steps + 1)}
    snapshot = attrs.get("snapshot")
    if snapshot is None and "snapshot" in infos and len(infos["snapshot"]):
        snapshot = infos["snapshot"][0]
    snapshot_step = attrs.get("snapshot_step")
    if snapshot_step is None and "snapshot_step" in infos and len(infos["snapshot_step"]):
        snapshot_step = infos["snapshot_step"][0]
    extra = {k: _scalar(v) for k, v in attrs.items() if k not in ("id", "seed", "snapshot", "snapshot_step")}
    return Episode(
        observations=np.asarray(raw["observations"]).reshape(steps + 1, info.obs_dim),
        actions=np.asarray(raw["actions"]).reshape(steps, info.action_dim),
        rewards=np.asarray(raw["rewards"]),
        terminations=np.asarray(raw["terminations"], dtype=bool),
        truncations=np.asarray(raw["truncations"], dtype=bool),
        infos=infos,
        id=int(raw["id"]),
        seed=None if attrs.get("seed") is None else int(attrs["seed"]),
        snapshot=None if snapshot is None else int(snapshot),
        snapshot_step=None if snapshot_step is None else int(snapshot_step),
        metadata=extra,
    )


def _flat_size(space: gym.Space, what: str) -> int:
    if space.shape is None:
        raise ValueError(f"{what} ({type(space).__name__}) has no shape; the data holds flat arrays")
    return int(np.prod(space.shape))


def _flatten(infos: dict[str, Any], prefix: str = "") -> dict[str, np.ndarray]:
    out: dict[str, np.ndarray] = {}
    for key, value in infos.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(_flatten(value, f"{name}/"))
        else:
            array = np.asarray(value)
            if array.ndim >= 1 and array.dtype.kind in "biuf":
                out[name] = array
    return out


def _scalar(value: Any) -> Any:
    return value.item() if isinstance(value, np.generic) else value


def _task_of(env_spec: Any) -> str | None:
    env_id = getattr(env_spec, "id", None)
    if not env_id or not env_id.startswith("mbrl_gym/"):
        return None
    from mbrl_gym.envs.task_spec import parse_task_name

    try:
        return "-".join(parse_task_name(env_id))
    except ValueError:
        return None


def _control_dt_of(env_spec: Any) -> float | None:
    kwargs = getattr(env_spec, "kwargs", None) or {}
    value = kwargs.get("control_timestep")
    if value is not None:
        return float(value)
    task = _task_of(env_spec)
    if task is None:
        return None
    from mbrl_gym.envs.task_spec import get_task_spec

    return get_task_spec(task).default_control_dt
