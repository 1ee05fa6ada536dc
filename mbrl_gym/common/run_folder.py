"""A job's output folder: the config it was started with, its progress, and one process at a time.

Every long job (collect, train-model, evaluate, an experiment) writes into a folder it can resume from.
The rules are the same for all of them, so they live here once:

- ``config.json`` is the job's identity. The first run records it; a rerun with another config is
  refused with the fields that differ (``RunFolder.claim``), unless the folder holds no results yet.
- State files (the job's own progress) are JSON written atomically; a corrupt one is named in a
  one-line error with the remedy, never a traceback (``RunFolder.read_json``).
- A lock file holding the owner's pid keeps a second process out (``RunFolder.lock``); a stale lock
  (its process is gone) is taken over.

A job reads only its own folder through this module; what another job needs of it (where a
collection's dataset is, the best metrics of a training run) that job's module says.
"""

from __future__ import annotations

import contextlib
import json
import os
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Any

from mbrl_gym.common.io import atomic_write_json, make_out_dir

CONFIG_FILE = "config.json"
LOCK_FILE = ".lock"


def config_differences(before: Any, after: Any, where: str = "") -> list[str]:
    """``"field: old -> new"`` for every leaf that differs between two JSON values (dotted paths)."""
    if isinstance(before, dict) and isinstance(after, dict):
        return [
            line
            for key in sorted(set(before) | set(after))
            for line in config_differences(before.get(key), after.get(key), f"{where}.{key}" if where else key)
        ]
    return [] if before == after else [f"{where}: {before!r} -> {after!r}"]


def _as_json(value: Any) -> Any:
    """``value`` as it reads back from JSON (tuples become lists), so saved and current compare equal."""
    return json.loads(json.dumps(value))


def comparable(record: dict[str, Any], leave_out: Iterable[str] = ("versions", "machine")) -> dict[str, Any]:
    """``record`` as JSON values without the keys that describe where it ran rather than what it is."""
    plain = _as_json(record)
    for key in leave_out:
        plain.pop(key, None)
    return plain


class RunFolder:
    """The output folder of one job.

    Args:
        root: the folder; created (with its parents) on first use, with a one-line error where it cannot be.
        job: what runs in it, for messages: ``"collection"``, ``"evaluation"``, ``"training run"``.
        remedy: what the user can do when the folder holds another job, e.g. ``"use another --out folder
            or delete this one"``.
    """

    def __init__(self, root: str | Path, job: str, remedy: str = "use another --out folder or delete this one"):
        self.root = Path(root)
        self.job = job
        self.remedy = remedy

    def __repr__(self) -> str:
        return f"RunFolder({str(self.root)!r}, job={self.job!r})"

    def path(self, *parts: str) -> Path:
        return self.root.joinpath(*parts)

    def create(self) -> RunFolder:
        """Create the folder (``check_out_dir``'s errors where it cannot be); returns self."""
        make_out_dir(self.root, f"{self.job} folder")
        return self

    # -- the config ------------------------------------------------------------------------------

    def saved_config(self) -> dict[str, Any] | None:
        """The config recorded by the first run, or None where there is none yet."""
        return self.read_json(CONFIG_FILE)

    def claim(
        self,
        config: dict[str, Any],
        *,
        compared: Callable[[dict[str, Any]], dict[str, Any]] = comparable,
        has_results: bool = True,
        results: str = "results",
    ) -> bool:
        """Make this folder the job's with ``config`` (written to ``config.json``); True where it was new.

        Args:
            config: the JSON record of the job (it may carry versions and the machine it ran on).
            compared: the part of a record that must match the recorded one: by default all but
                ``versions`` and ``machine``; leave out too what a rerun may change (thread counts).
            has_results: whether the folder holds results of the recorded config. Without results a
                different config takes the folder over.
            results: what those results are, for the message (``"3 finished episode(s)"``).

        Raises:
            ValueError: the folder holds results of another config; names every field that differs.
        """
        self.create()
        new = not self.path(CONFIG_FILE).exists()
        # Without results the recorded config binds nothing, so an unreadable one is simply replaced.
        saved = self.saved_config() if has_results else None
        if saved is not None:
            changed = config_differences(compared(saved), compared(_as_json(config)))
            if changed:
                raise ValueError(
                    f"{self.root} holds {results} of {_article(self.job)} {self.job} with another config "
                    f"({'; '.join(changed)}); "
                    f"{self.remedy}"
                )
        atomic_write_json(self.path(CONFIG_FILE), config)
        return new

    # -- state files -----------------------------------------------------------------------------

    def read_json(self, name: str, default: Any = None) -> Any:
        """The JSON file ``name`` of this folder, ``default`` where it does not exist.

        Raises:
            ValueError: the file is not valid JSON; names it and says to start over.
        """
        path = self.path(name)
        try:
            text = path.read_text()
        except FileNotFoundError:
            return default
        try:
            return json.loads(text)
        except json.JSONDecodeError as error:
            raise self.corrupt(path, error) from None

    def write_json(self, name: str, data: Any) -> Path:
        """Write ``data`` to the file ``name`` atomically (a crash leaves the old file or the new one)."""
        path = self.path(name)
        atomic_write_json(path, data)
        return path

    def corrupt(self, path: Path, error: BaseException | str) -> ValueError:
        """The one-line error for an unreadable file of this folder, with the remedy."""
        if isinstance(error, BaseException):
            reason = " ".join(str(error).split()) or "empty or truncated"
            reason = f"{type(error).__name__}: {reason}"
        else:
            reason = error
        return ValueError(f"{path} is corrupt ({reason}); delete {self.root} to start the {self.job} over")

    def missing(self, path: Path) -> ValueError:
        return ValueError(f"{path} is missing; delete {self.root} to start the {self.job} over")

    # -- one process at a time -------------------------------------------------------------------

    @contextlib.contextmanager
    def lock(self) -> Iterator[None]:
        """Hold the folder for this process: a lock file with our pid.

        A lock whose process is gone is stale and taken over; so is one holding our own pid, which
        is a killed run's in a new container (pids repeat there), since a job does not lock twice.

        Raises:
            ValueError: another live process holds it (names its pid).
        """
        self.create()
        lock = self.path(LOCK_FILE)
        for _ in range(2):
            try:
                fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
            except FileExistsError:
                pid = _lock_owner(lock)
                if pid and pid != os.getpid() and _alive(pid):
                    raise ValueError(f"{self.root} is in use by another {self.job} process (pid {pid})") from None
                lock.unlink(missing_ok=True)
                continue
            with os.fdopen(fd, "w") as handle:
                handle.write(str(os.getpid()))
            break
        else:
            raise ValueError(f"could not lock {self.root} ({lock} keeps reappearing)")
        try:
            yield
        finally:
            lock.unlink(missing_ok=True)


def _article(noun: str) -> str:
    return "an" if noun[:1].lower() in "aeiou" else "a"


def _lock_owner(lock: Path) -> int:
    try:
        return int(lock.read_text().strip() or 0)
    except (OSError, ValueError):
        return 0


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True  # it exists, owned by another user
    return True
