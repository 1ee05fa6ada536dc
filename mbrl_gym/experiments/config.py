"""What an experiment is: variants (model, training, planner, dataset and evaluation overrides) over tasks and seeds.

Overrides are checked when a config is built, so a misspelt field fails before anything runs, with an error
naming the variant and the field.
"""

from __future__ import annotations

import dataclasses
import json
import re
from typing import Any

from mbrl_gym.common.config import JsonConfig
from mbrl_gym.data.config import CollectConfig
from mbrl_gym.envs.task_spec import parse_task_name
from mbrl_gym.models.config import ModelConfig, TrainingConfig
from mbrl_gym.planning.config import TRUE_MODEL, PlannerConfig

MODEL_KINDS = ("deterministic", "stochastic", TRUE_MODEL)
# The EvaluationConfig fields a variant may change; task, model and seed are the runner's.
EVALUATION_FIELDS = ("control_dt", "time_limit_s", "episodes", "n_threads", "device")
# CollectConfig fields the runner sets itself for each task's dataset.
_COLLECT_RESERVED = ("task",)


def _canonical_task(task: str) -> str:
    domain, name = parse_task_name(task)  # ValueError naming an unknown task
    return f"{domain}-{name}"


def _check_json(owner: str, kind: str, value: Any) -> None:
    if not isinstance(value, dict):
        raise ValueError(f"{owner}: {kind} must be a dict, got {type(value).__name__}")
    try:
        json.dumps(value)
    except TypeError as error:
        raise ValueError(f"{owner}: {kind} must hold JSON values: {error}") from None


def _check_overrides(owner: str, kind: str, overrides: dict[str, Any], cls: type[JsonConfig], base: Any) -> None:
    """Build ``cls`` with the overrides so an unknown field or a bad value fails now, naming where it came from."""
    try:
        base.replace(**overrides)
    except (ValueError, TypeError) as error:
        raise ValueError(f"{owner}: bad {kind}: {error}") from None


def _plain(value: Any) -> Any:
    """JSON's view of a value (tuples as lists), so a config compares equal to its reloaded self."""
    return json.loads(json.dumps(value))


@dataclasses.dataclass(frozen=True)
class Variant(JsonConfig):
    """One arm of an experiment: a model type plus overrides of the Table 1 presets.

    Attributes:
        label: unique name within the experiment, used in run ids, tables and legends.
        model: ``"deterministic"`` or ``"stochastic"`` (a learned ensemble, trained per seed), or ``"true"``
            (``TRUE_MODEL``: plan with the simulator; no dataset, no training).
        model_overrides: fields of ``ModelConfig`` over the task's Table 1 preset
            (e.g. ``{"n_members": 1}``, ``{"dt": 0.04}`` in seconds).
        training_overrides: fields of ``TrainingConfig`` (e.g.
            ``{"multi_step_horizon": 5}``, ``{"input_noise": 0.01}``).
        planner_overrides: fields of ``PlannerConfig`` over the task's Table 1
            planner (e.g. ``{"replan_interval_s": 0.04}``).
        evaluation_overrides: fields of ``EvaluationConfig`` among
            ``control_dt`` (s), ``time_limit_s`` (s), ``episodes``, ``n_threads``, ``device``.
        snapshots: train only on these snapshots' episodes (the dataset-quality study); None: all.
        train_task: the task whose dataset trains the model (task transfer); None: the task planned on.
        tasks: the tasks this variant applies to; None: all of the experiment's.
        series: legend entry of a line plot (e.g. ``"deterministic"``); None: the label.
        x: the variant's value on a line plot's x axis (e.g. the ensemble size); None: drawn as a bar.
    """

    label: str
    model: str = "deterministic"
    model_overrides: dict[str, Any] = dataclasses.field(default_factory=dict)
    training_overrides: dict[str, Any] = dataclasses.field(default_factory=dict)
    planner_overrides: dict[str, Any] = dataclasses.field(default_factory=dict)
    evaluation_overrides: dict[str, Any] = dataclasses.field(default_factory=dict)
    snapshots: tuple[int, ...] | None = None
    train_task: str | None = None
    tasks: tuple[str, ...] | None = None
    series: str | None = None
    x: float | None = None

    def _validate(self) -> None:
        if not self.label.strip():
            raise ValueError(f"a variant needs a non-empty label, got {self.label!r}")
        owner = f"variant {self.label!r}"
        for name in ("model_overrides", "training_overrides", "planner_overrides", "evaluation_overrides"):
            _check_json(owner, name, getattr(self, name))
            object.__setattr__(self, name, _plain(getattr(self, name)))  # equal to itself after a JSON trip
        if self.model not in MODEL_KINDS:
            raise ValueError(f"{owner}: model must be one of {MODEL_KINDS}, got {self.model!r}")
        if not self.learned and (self.model_overrides or self.training_overrides or self.snapshots or self.train_task):
            raise ValueError(f"{owner}: the true model takes no model/training overrides, snapshots or train_task")
        _check_overrides(owner, "model_overrides", self.model_overrides, ModelConfig, ModelConfig())
        if "kind" in self.model_overrides:
            raise ValueError(f"{owner}: set the model type with model=..., not model_overrides['kind']")
        _check_overrides(owner, "training_overrides", self.training_overrides, TrainingConfig, TrainingConfig())
        _check_overrides(owner, "planner_overrides", self.planner_overrides, PlannerConfig, PlannerConfig())
        unknown = sorted(set(self.evaluation_overrides) - set(EVALUATION_FIELDS))
        if unknown:
            raise ValueError(f"{owner}: evaluation_overrides has no field(s) {unknown}; fields are {EVALUATION_FIELDS}")
        if self.evaluation_overrides:
            # Imported here: the evaluation module loads torch and the planner, which most variants never need.
            from mbrl_gym.evaluation.runner import EvaluationConfig

            base = EvaluationConfig(task="cartpole-swingup")  # any task: the fields a variant sets do not depend on it
            _check_overrides(owner, "evaluation_overrides", self.evaluation_overrides, EvaluationConfig, base)
        if self.snapshots is not None:
            if not self.snapshots or min(self.snapshots) < 0:
                raise ValueError(f"{owner}: snapshots must be non-negative snapshot indices, got {self.snapshots}")
        if self.train_task is not None:
            object.__setattr__(self, "train_task", _canonical_task(self.train_task))
        if self.tasks is not None:
            object.__setattr__(self, "tasks", tuple(_canonical_task(t) for t in self.tasks))

    @property
    def learned(self) -> bool:
        """Whether the variant plans with a trained ensemble (not ``TRUE_MODEL``, the simulator)."""
        return self.model != TRUE_MODEL

    @property
    def series_name(self) -> str:
        return self.series or self.label

    def slug(self) -> str:
        """The label as a file-name-safe string."""
        return re.sub(r"[^A-Za-z0-9._-]+", "_", self.label).strip("_") or "variant"


@dataclasses.dataclass(frozen=True)
class ExperimentConfig(JsonConfig):
    """A study: variants x tasks x seeds, and how big (datasets, training, episodes).

    Precedence of settings, lowest first: the task's Table 1 preset, the experiment's ``model_overrides`` /
    ``training_overrides`` / ``planner_overrides`` (sizes such as ``--quick``'s), the variant's.

    Attributes:
        name: the experiment's name (``mbrl-gym experiment NAME``).
        tasks: tasks planned on, e.g. ``("cartpole-swingup",)``.
        seeds: seeds; each seeds a model's training and the evaluation's environments and planner.
        variants: the arms compared.
        episodes: evaluation episodes per run (seed); the report's percentiles pool seeds x episodes.
        time_limit_s: evaluation episode length in seconds; None: dm_control's full episode.
        collect: ``CollectConfig`` fields (all but ``task``) of the datasets the runner
            collects; a field other than ``hyperparams`` may be a dict task -> value (e.g. ``control_dt`` in
            seconds per task); a task missing from it gets CollectConfig's default.
        datasets: task -> an existing collection folder (or Minari dataset) to use instead of collecting.
        default_dataset_dir: folder pattern with ``{task}`` used for tasks not in ``datasets``: an existing
            collection there is used (and finished if it was interrupted), a missing one is collected there.
            None: collect into the results folder's cache.
        model_overrides, training_overrides, planner_overrides: experiment-wide overrides (see above).
        description: what the study asks, one paragraph.
        paper_ref: where it is in the paper (e.g. ``"Fig. 4, Sec. 4.4"``).
        x_label: the x axis of the figure where variants have ``x`` values.
        x_log: draw that axis on a log scale.
        quick: whether this is the smoke-test size.
    """

    name: str
    tasks: tuple[str, ...]
    variants: tuple[Variant, ...]
    seeds: tuple[int, ...] = (0,)
    episodes: int = 5
    time_limit_s: float | None = None
    collect: dict[str, Any] = dataclasses.field(default_factory=dict)
    datasets: dict[str, str] = dataclasses.field(default_factory=dict)
    default_dataset_dir: str | None = None
    model_overrides: dict[str, Any] = dataclasses.field(default_factory=dict)
    training_overrides: dict[str, Any] = dataclasses.field(default_factory=dict)
    planner_overrides: dict[str, Any] = dataclasses.field(default_factory=dict)
    description: str = ""
    paper_ref: str = ""
    x_label: str | None = None
    x_log: bool = False
    quick: bool = False

    def _validate(self) -> None:
        owner = f"experiment {self.name!r}"
        variants = self.variants  # Variant instances: the base class built any given as dicts
        if not variants:
            raise ValueError(f"{owner}: variants must be a non-empty list of Variant (or dicts of its fields)")
        labels = [v.label for v in variants]
        duplicates = sorted({label for label in labels if labels.count(label) > 1})
        if duplicates:
            raise ValueError(f"{owner}: variant labels must be unique, repeated: {duplicates}")
        slugs = [v.slug() for v in variants]
        if len(set(slugs)) != len(slugs):
            raise ValueError(f"{owner}: variant labels collide as file names: {slugs}")
        tasks = tuple(_canonical_task(t) for t in self.tasks)
        if not tasks:
            raise ValueError(f"{owner}: needs at least one task")
        object.__setattr__(self, "tasks", tasks)
        seeds = self.seeds
        if not seeds or min(seeds) < 0:
            raise ValueError(f"{owner}: seeds must be a non-empty list of non-negative integers, got {self.seeds!r}")
        if len(set(seeds)) != len(seeds):
            raise ValueError(f"{owner}: seeds repeat: {seeds}")
        if self.episodes < 1:
            raise ValueError(f"{owner}: episodes must be a positive integer, got {self.episodes!r}")
        if self.time_limit_s is not None and not self.time_limit_s > 0:
            raise ValueError(f"{owner}: time_limit_s must be a positive number of seconds, got {self.time_limit_s!r}")
        for name in ("model_overrides", "training_overrides", "planner_overrides", "collect", "datasets"):
            _check_json(owner, name, getattr(self, name))
            object.__setattr__(self, name, _plain(getattr(self, name)))
        _check_overrides(owner, "model_overrides", self.model_overrides, ModelConfig, ModelConfig())
        _check_overrides(owner, "training_overrides", self.training_overrides, TrainingConfig, TrainingConfig())
        _check_overrides(owner, "planner_overrides", self.planner_overrides, PlannerConfig, PlannerConfig())
        for task in tasks:
            self.collect_config(task)  # ValueError naming a bad collect field
        datasets = {_canonical_task(t): str(p) for t, p in self.datasets.items()}
        object.__setattr__(self, "datasets", datasets)
        if self.default_dataset_dir is not None and "{task}" not in self.default_dataset_dir:
            raise ValueError(f"{owner}: default_dataset_dir must contain '{{task}}', got {self.default_dataset_dir!r}")
        used = [v.label for v in variants if v.tasks is None or set(v.tasks) & set(tasks)]
        if not used:
            raise ValueError(f"{owner}: no variant applies to the tasks {list(tasks)}")

    def to_dict(self) -> dict[str, Any]:
        return _plain(dataclasses.asdict(self))

    def collect_config(self, task: str) -> CollectConfig:
        """The ``CollectConfig`` of ``task``'s dataset when the runner collects it."""
        fields = dict(self.collect)
        reserved = sorted(set(fields) & set(_COLLECT_RESERVED))
        if reserved:
            raise ValueError(f"experiment {self.name!r}: collect may not set {reserved} (the runner sets it per task)")
        for name in list(fields):
            # A dict is a per-task value (hyperparams is a dict itself); a task it does not list gets the default.
            if name != "hyperparams" and isinstance(fields[name], dict):
                if task in fields[name]:
                    fields[name] = fields[name][task]
                else:
                    del fields[name]
        try:
            return CollectConfig.from_dict({"task": task, **fields})
        except (ValueError, TypeError) as error:
            raise ValueError(f"experiment {self.name!r}: bad collect settings for {task}: {error}") from None

    def variants_for(self, task: str) -> tuple[Variant, ...]:
        """The variants run on ``task``."""
        return tuple(v for v in self.variants if v.tasks is None or task in v.tasks)
