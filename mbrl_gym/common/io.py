"""Files written so that a crash never leaves a half-written one: write a temporary file, then rename."""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any


def _default_mode() -> int:
    """The mode ``open()`` would give a new file: 0o666 less the process's umask."""
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


def check_out_dir(path: str | Path, what: str = "output folder") -> Path:
    """Check, without creating anything, that ``path`` can be a job's output folder: an existing folder this
    process may write to, or a new one whose nearest existing ancestor is such a folder.

    Args:
        path: the folder.
        what: its name in error messages, e.g. ``"--out"``.

    Returns:
        ``path`` as a Path.

    Raises:
        ValueError: one line naming the folder: a file of that name (or a file among its parents), or a folder
            this process may not write to.
    """
    path = Path(path).expanduser()
    existing = path
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        if existing == path:
            raise ValueError(f"{what} {str(path)!r} is a file, not a folder; give a folder path")
        raise ValueError(f"{what} {str(path)!r} cannot be a folder: {str(existing)!r} is a file; give another path")
    if not os.access(existing, os.W_OK | os.X_OK):
        where = "" if existing == path else f" (its parent {str(existing)!r} is not writable)"
        raise ValueError(f"{what} {str(path)!r} is read-only for this user{where}; give a folder you may write to")
    return path


def make_out_dir(path: str | Path, what: str = "output folder") -> Path:
    """Create ``path`` (and its parents) for a job's outputs, with ``check_out_dir``'s one-line errors
    instead of a traceback where it cannot be.

    Returns:
        ``path`` as a Path.
    """
    path = check_out_dir(path, what)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as error:  # a read-only file system, a full disk, a race with another process
        raise ValueError(f"{what} {str(path)!r} cannot be created: {error.strerror or error}") from None
    return path


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        # mkstemp makes the file private (0o600); give it the mode a plain write would have.
        os.fchmod(fd, _default_mode())
        with os.fdopen(fd, "wb") as handle:
            handle.write(data)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_text(path: str | Path, text: str) -> None:
    atomic_write_bytes(path, text.encode())


def atomic_write_json(path: str | Path, data: Any) -> None:
    atomic_write_text(path, json.dumps(data, indent=2, sort_keys=True, default=_jsonable) + "\n")


def _jsonable(value: Any) -> Any:
    import numpy as np

    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"cannot write {type(value).__name__} as JSON")
