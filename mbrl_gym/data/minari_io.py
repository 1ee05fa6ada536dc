"""Writing episodes as a Minari dataset, and finding and opening Minari datasets with clear errors."""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import warnings
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

import gymnasium as gym

from mbrl_gym.data.collection_state import collection_dataset_path
from mbrl_gym.data.episode import Episode

# Key of mbrl_gym's own block in a dataset's metadata.json.
METADATA_KEY = "mbrl_gym"


@contextlib.contextmanager
def minari_root(path: str | Path) -> Iterator[Path]:
    """Point Minari's ``MINARI_DATASETS_PATH`` at ``path`` for the duration (restored afterwards)."""
    previous = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(path)
    try:
        yield Path(path)
    finally:
        if previous is None:
            os.environ.pop("MINARI_DATASETS_PATH", None)
        else:
            os.environ["MINARI_DATASETS_PATH"] = previous


def write_dataset(
    dataset_id: str,
    batches: Iterable[list[Episode]],
    env: gym.Env,
    root: str | Path,
    metadata: dict[str, Any],
    *,
    algorithm_name: str | None = None,
    description: str | None = None,
    ref_max_score: float | None = None,
):
    """Create Minari dataset ``dataset_id`` under ``root`` from batches of episodes.

    Args:
        dataset_id: Minari id, ending in ``-v<N>``.
        batches: lists of episodes, written batch by batch (one batch in memory at a time).
        env: the environment made with ``gym.make`` (its spec, with kwargs, goes into the dataset).
        root: the Minari datasets folder (what ``MINARI_DATASETS_PATH`` would name).
        metadata: JSON-able dict stored under ``"mbrl_gym"`` in the dataset's metadata.
        algorithm_name: Minari's ``algorithm_name``.
        description: Minari's ``description``.
        ref_max_score: the return of a perfect episode; with a reference minimum of 0 it makes
            ``minari.get_normalized_score(...) x 1000`` the normalised score. Passing it also keeps Minari
            from running 100 random episodes to estimate reference scores.

    Returns:
        The ``MinariDataset``. Each episode's ``snapshot``, ``snapshot_step`` and ``metadata`` scalars go into
        its HDF5 attributes (``storage.get_episode_metadata``).
    """
    import minari

    root = Path(root).expanduser().resolve()  # Minari's size accounting breaks on relative paths
    batches = iter(batches)
    first = next(batches, None)
    if not first:
        raise ValueError(f"no episodes to write to {dataset_id}")
    with minari_root(root), warnings.catch_warnings():
        # Minari warns about every optional field left empty (code_permalink, author_email, ...).
        warnings.filterwarnings("ignore", category=UserWarning, module=r"minari.*")
        dataset = minari.create_dataset_from_buffers(
            dataset_id=dataset_id,
            buffer=[e.to_buffer() for e in first],
            env=env,
            eval_env=env.spec,
            algorithm_name=algorithm_name,
            author="mbrl_gym",
            description=description,
            ref_min_score=0.0 if ref_max_score is not None else None,
            ref_max_score=ref_max_score,
        )
        attrs = [_episode_attrs(e) for e in first]
        for batch in batches:
            dataset.update_dataset_from_buffer([e.to_buffer() for e in batch])
            attrs.extend(_episode_attrs(e) for e in batch)
        dataset.storage.update_episode_metadata(attrs, range(len(attrs)))
        dataset.storage.update_metadata({METADATA_KEY: json.loads(json.dumps(metadata, default=_json_default))})
    return dataset


def _episode_attrs(episode: Episode) -> dict[str, Any]:
    attrs: dict[str, Any] = {}
    if episode.snapshot is not None:
        attrs["snapshot"] = int(episode.snapshot)
        if episode.snapshot_step is not None:
            attrs["snapshot_step"] = int(episode.snapshot_step)
    for key, value in episode.metadata.items():
        if isinstance(value, (bool, int, float, str)):
            attrs[key] = value
    return attrs


def dataset_path(root: str | Path, dataset_id: str) -> Path:
    """Folder of dataset ``dataset_id`` under a Minari root (it holds ``data/``)."""
    return Path(root) / dataset_id


def replace_dir(src: Path, dst: Path) -> None:
    """Move folder ``src`` to ``dst``, replacing what was there (the rename is the commit)."""
    if dst.exists():
        shutil.rmtree(dst)
    os.replace(src, dst)


def _json_default(value: Any) -> Any:
    import numpy as np

    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (Path, set, tuple)):
        return str(value) if isinstance(value, Path) else list(value)
    raise TypeError(f"cannot store {type(value).__name__} in dataset metadata")


def open_minari(source: Any):
    """``(MinariDataset, folder)`` for any ``source`` ``load_episodes`` takes, with clear errors."""
    from minari.dataset.minari_dataset import MinariDataset

    if isinstance(source, MinariDataset):
        return source, Path(source.storage.data_path).parent
    data_path = _find_data_path(source)
    metadata_file = data_path / "metadata.json"
    try:
        metadata = json.loads(metadata_file.read_text())
    except json.JSONDecodeError as error:
        raise ValueError(f"{metadata_file} is corrupt (not valid JSON: {error})") from None
    if metadata.get("data_format", "hdf5") == "hdf5":
        _check_hdf5(data_path / "main_data.hdf5")
    try:
        dataset = MinariDataset(data_path)
    except (ValueError, KeyError, OSError, TypeError, AssertionError) as error:
        raise ValueError(
            f"{data_path.parent} is not a readable Minari dataset ({type(error).__name__}: {error})"
        ) from None
    return dataset, data_path.parent


def _find_data_path(source: Any) -> Path:
    from minari.storage.datasets_root_dir import get_dataset_path

    path = Path(source).expanduser()
    if path.is_file():
        path = path.parent
    if path.is_dir():
        path = collection_dataset_path(path) or path  # a collect folder names its dataset
        if (path / "data" / "metadata.json").exists():
            return path / "data"
        if (path / "metadata.json").exists():
            return path
        found = sorted(p.parent for p in path.rglob("data/metadata.json"))
        if len(found) == 1:
            return found[0]
        if found:
            names = ", ".join(str(p.parent.relative_to(path)) for p in found)
            raise ValueError(f"{path} holds several Minari datasets ({names}); name one")
        raise ValueError(f"{path} holds no Minari dataset (no data/metadata.json)")
    if isinstance(source, str) and not source.endswith((".hdf5", ".json")):
        candidate = get_dataset_path(source) / "data"
        if (candidate / "metadata.json").exists():
            return candidate
        raise FileNotFoundError(
            f"no dataset {source!r}: neither a path nor a Minari id under {get_dataset_path()} "
            "(set MINARI_DATASETS_PATH or pass the dataset's folder)"
        )
    raise FileNotFoundError(f"no dataset at {path}")


def _check_hdf5(file: Path) -> None:
    import h5py

    if not file.exists():
        raise ValueError(f"{file} is missing: the dataset's data file was never written or was deleted")
    if file.stat().st_size == 0:
        raise ValueError(f"{file} is empty (0 bytes): the dataset holds no data")
    try:
        with h5py.File(file, "r") as handle:
            handle.keys()
    except OSError as error:
        raise ValueError(f"{file} is corrupt (not a readable HDF5 file: {error})") from None
