"""The stage graph's vocabulary: what a job is, how it is named, and what it returns.

A job id reads ``"<kind>:<key>"`` on disk and in error messages (``"train:cartpole-swingup-deterministic-1a2b"``,
``"evaluate:cartpole-swingup__det__s0"``); ``JobId`` is that string parsed once, so no caller splits it. A
stage's outcome crosses a process or Ray boundary as a ``StageOutcome``: success with the stage's result,
or failure with the error, its traceback and the stage that failed first.
"""

from __future__ import annotations

import dataclasses
import enum
from typing import Any


class StageKind(enum.StrEnum):
    """The three stages of a run, in the order they depend on each other."""

    DATASET = "dataset"
    TRAIN = "train"
    EVALUATE = "evaluate"


@dataclasses.dataclass(frozen=True)
class JobId:
    """A stage job's name: its kind and the key of what it makes (a dataset, a model, a run).

    Attributes:
        kind: the stage.
        key: the ``DatasetJob`` or ``TrainJob`` key, or the run id of an evaluation.
    """

    kind: StageKind
    key: str

    def __str__(self) -> str:
        return f"{self.kind.value}:{self.key}"

    @classmethod
    def parse(cls, text: str) -> JobId:
        """The id written as ``"<kind>:<key>"`` (the key may hold colons itself).

        Raises:
            ValueError: the text has no kind, an unknown one, or no key.
        """
        kind, sep, key = text.partition(":")
        if not sep or not key:
            raise ValueError(f"job id {text!r} must read '<stage>:<key>', e.g. 'train:cartpole-swingup-det-1a2b'")
        try:
            return cls(StageKind(kind), key)
        except ValueError:
            stages = ", ".join(k.value for k in StageKind)
            raise ValueError(f"job id {text!r}: unknown stage {kind!r}; stages are {stages}") from None


@dataclasses.dataclass(frozen=True)
class Job:
    """One node of the stage graph.

    Attributes:
        id: the job's name; its kind picks the stage function.
        payload: the stage's input, JSON values only (it travels to a worker process or a Ray task).
        needs: the jobs whose results it waits for.
    """

    id: JobId
    payload: dict[str, Any]
    needs: tuple[JobId, ...] = ()

    @property
    def kind(self) -> StageKind:
        return self.id.kind


@dataclasses.dataclass(frozen=True)
class StageOutcome:
    """What one stage job returned.

    Attributes:
        ok: whether the stage finished.
        result: the stage's output on success (paths, wall seconds, metrics); empty on failure.
        error: on failure, ``"ErrorType: message"``, one line.
        traceback: on failure, the formatted traceback ("" where the worker died without one).
        failed_stage: on failure, the job that failed first (this one, or one it needed).
        wall_s: on failure, seconds the stage ran before it failed (None where unknown).
    """

    ok: bool
    result: dict[str, Any] = dataclasses.field(default_factory=dict)
    error: str = ""
    traceback: str = ""
    failed_stage: JobId | None = None
    wall_s: float | None = None

    @classmethod
    def success(cls, result: dict[str, Any]) -> StageOutcome:
        return cls(ok=True, result=result)

    @classmethod
    def failure(cls, error: BaseException | str, traceback: str = "", wall_s: float | None = None) -> StageOutcome:
        """A failed stage; an exception becomes ``"ErrorType: message"``."""
        text = f"{type(error).__name__}: {error}" if isinstance(error, BaseException) else error
        return cls(ok=False, error=text, traceback=traceback, wall_s=wall_s)

    def blamed_on(self, job: JobId) -> StageOutcome:
        """This outcome with ``failed_stage`` set to ``job`` where it names none yet (a success is returned as is)."""
        if self.ok or self.failed_stage is not None:
            return self
        return dataclasses.replace(self, failed_stage=job)

    def caused(self, job: JobId, cause: JobId) -> StageOutcome:
        """The failure of ``job`` that this failure of the job ``cause`` it needed brings about."""
        return StageOutcome(
            ok=False,
            error=f"{cause} failed: {self.error}",
            traceback=self.traceback,
            failed_stage=self.failed_stage or cause,
        )

    def to_dict(self) -> dict[str, Any]:
        """The JSON form: ``{"ok": True, **result}`` or ``{"ok": False, "error": ..., "traceback": ...}``."""
        if self.ok:
            return {"ok": True, **self.result}
        record: dict[str, Any] = {"ok": False, "error": self.error, "traceback": self.traceback}
        if self.wall_s is not None:
            record["wall_s"] = self.wall_s
        if self.failed_stage is not None:
            record["failed_stage"] = str(self.failed_stage)
        return record

    @classmethod
    def from_dict(cls, record: dict[str, Any]) -> StageOutcome:
        """The outcome ``to_dict`` wrote."""
        if record.get("ok"):
            return cls.success({k: v for k, v in record.items() if k != "ok"})
        failed = record.get("failed_stage")
        return cls(
            ok=False,
            error=str(record.get("error", "")),
            traceback=str(record.get("traceback", "")),
            failed_stage=JobId.parse(failed) if failed else None,
            wall_s=record.get("wall_s"),
        )


__all__ = ["Job", "JobId", "StageKind", "StageOutcome"]
