"""JsonConfig checks every field against its annotation at construction, on a small config and on every real one."""

from __future__ import annotations

import dataclasses
import functools
import json
import re
import typing
from pathlib import Path
from typing import Any, Literal

import numpy as np
import pytest

import mbrl_gym.demo
import mbrl_gym.evaluation.runner
import mbrl_gym.experiments.config
from mbrl_gym import cli
from mbrl_gym.agents import AgentConfig, DistillConfig, ValueConfig
from mbrl_gym.common.config import JsonConfig
from mbrl_gym.data.config import CollectConfig
from mbrl_gym.demo import DemoConfig
from mbrl_gym.evaluation.runner import EvaluationConfig
from mbrl_gym.experiments.config import ExperimentConfig, Variant
from mbrl_gym.experiments.registry import get_experiment
from mbrl_gym.models.config import ModelConfig, TrainingConfig
from mbrl_gym.planning.config import PlannerConfig


@dataclasses.dataclass(frozen=True)
class Inner(JsonConfig):
    size: int = 1


@dataclasses.dataclass(frozen=True)
class Sample(JsonConfig):
    count: int = 1
    rate: float = 0.5
    flag: bool = False
    name: str = "a"
    mode: Literal["fast", "slow"] = "fast"
    limit: int | None = None
    step: float | None = None
    widths: tuple[int, ...] = (1, 2)
    extra: dict[str, Any] = dataclasses.field(default_factory=dict)
    paths: dict[str, str] = dataclasses.field(default_factory=dict)
    inner: Inner = Inner()
    inners: tuple[Inner, ...] = ()

    def _validate(self) -> None:
        # The hook sees the stored types, so a range check needs no type guard of its own.
        if self.count < 1:
            raise ValueError(f"Sample.count must be >= 1, got {self.count}")
        seen.append((type(self.rate), type(self.widths)))


seen: list[tuple[type, type]] = []


@dataclasses.dataclass(frozen=True)
class Unsupported(JsonConfig):
    value: set[int] = dataclasses.field(default_factory=set)


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("count", 10.5, "Sample.count must be an integer, got 10.5 (float)"),
        ("count", 10.0, "Sample.count must be an integer, got 10.0 (float)"),
        ("count", "10", "Sample.count must be an integer, got '10' (str)"),
        ("count", True, "Sample.count must be an integer, got True (bool)"),
        ("count", np.float64(2.0), "Sample.count must be an integer, got np.float64(2.0) (float64)"),
        ("rate", float("nan"), "Sample.rate must be a finite number, got nan"),
        ("rate", float("-inf"), "Sample.rate must be a finite number, got -inf"),
        ("rate", np.float32("nan"), "Sample.rate must be a finite number, got nan"),
        ("rate", 10**400, "Sample.rate must be a finite number, got inf"),
        ("rate", "0.5", "Sample.rate must be a finite number, got '0.5' (str)"),
        ("rate", False, "Sample.rate must be a finite number, got False (bool)"),
        ("rate", None, "Sample.rate must be a finite number, got None (NoneType)"),
        ("flag", 1, "Sample.flag must be a bool, got 1 (int)"),
        ("flag", "yes", "Sample.flag must be a bool, got 'yes' (str)"),
        ("name", 3, "Sample.name must be a string, got 3 (int)"),
        ("mode", "medium", "Sample.mode must be one of 'fast', 'slow', got 'medium' (str)"),
        ("limit", 2.5, "Sample.limit must be an integer or None, got 2.5 (float)"),
        ("step", float("nan"), "Sample.step must be a finite number or None, got nan"),
        ("step", "0.1", "Sample.step must be a finite number or None, got '0.1' (str)"),
        ("widths", "12", "Sample.widths must be a list or tuple of integers, got '12' (str)"),
        ("widths", 3, "Sample.widths must be a list or tuple of integers, got 3 (int)"),
        ("widths", (1, 2.5), "Sample.widths[1] must be an integer, got 2.5 (float)"),
        ("extra", [("a", 1)], "Sample.extra must be a dict with strings as keys, got [('a', 1)] (list)"),
        ("extra", {1: "a"}, "Sample.extra key must be a string, got 1 (int)"),
        ("paths", {"a": 3}, "Sample.paths['a'] must be a string, got 3 (int)"),
        ("inner", 3, "Sample.inner must be a Inner (or a dict of its fields), got 3 (int)"),
        ("inner", {"size": 1.5}, "Sample.inner: Inner.size must be an integer, got 1.5 (float)"),
        ("inner", {"sise": 1}, r"Sample.inner: Inner has no field(s) ['sise']; fields are ['size']"),
        ("inners", ({"size": 1}, {"size": "2"}), "Sample.inners[1]: Inner.size must be an integer, got '2' (str)"),
    ],
)
def test_a_value_of_the_wrong_type_is_refused_naming_the_field(field, value, message):
    with pytest.raises(ValueError, match=f"^{re.escape(message)}$"):
        Sample(**{field: value})


def test_values_are_stored_in_their_annotated_form():
    seen.clear()
    config = Sample(
        count=np.int64(3),
        rate=2,
        flag=np.bool_(True),
        name=Path("runs") / "x",
        limit=np.int32(4),
        step=np.float32(0.25),
        widths=[4, np.int64(5)],
        inner={"size": 2},
        inners=[{"size": 3}, Inner(size=4)],
    )
    assert (config.count, config.rate, config.flag, config.limit, config.step) == (3, 2.0, True, 4, 0.25)
    assert [type(v) for v in (config.count, config.rate, config.flag, config.limit, config.step)] == [
        int,
        float,
        bool,
        int,
        float,
    ]
    assert config.name == str(Path("runs") / "x") and type(config.name) is str
    assert config.widths == (4, 5) and all(type(w) is int for w in config.widths)
    assert config.inner == Inner(size=2) and config.inners == (Inner(size=3), Inner(size=4))
    assert seen == [(float, tuple)]  # _validate ran once, after the conversion
    assert Sample(widths=np.array([1, 2])).widths == (1, 2)


def test_range_checks_run_in_validate_after_the_types():
    with pytest.raises(ValueError, match=r"^Sample.count must be >= 1, got 0$"):
        Sample(count=0)
    with pytest.raises(ValueError, match="Sample.count must be an integer"):
        Sample().replace(count=1.5)  # replace checks too


def test_a_saved_config_loads_back_equal(tmp_path):
    config = Sample(widths=(3,), extra={"k": [1, 2]}, inner=Inner(size=5), inners=(Inner(size=6),), step=0.1)
    config.save(tmp_path / "c.json")
    assert json.loads((tmp_path / "c.json").read_text())["widths"] == [3]  # JSON holds the tuple as a list
    assert Sample.load(tmp_path / "c.json") == config


def test_the_config_keeps_its_own_dicts():
    extra = {"k": 1}
    config = Sample(extra=extra)
    extra["k"] = 2
    assert config.extra == {"k": 1}


def test_an_annotation_without_a_rule_is_a_programming_error():
    with pytest.raises(TypeError, match="Unsupported.value: JsonConfig cannot check the annotation"):
        Unsupported()


# Every real config, each with a valid instance to vary one field of.
VALID: dict[type[JsonConfig], Any] = {
    PlannerConfig: PlannerConfig,
    ModelConfig: ModelConfig,
    TrainingConfig: TrainingConfig,
    CollectConfig: functools.partial(CollectConfig, task="cartpole-swingup"),
    EvaluationConfig: functools.partial(EvaluationConfig, task="cartpole-swingup"),
    DemoConfig: DemoConfig,
    AgentConfig: functools.partial(AgentConfig, task="cartpole-swingup"),
    ValueConfig: ValueConfig,
    DistillConfig: DistillConfig,
    Variant: functools.partial(Variant, label="v"),
    ExperimentConfig: functools.partial(get_experiment, "det-vs-sto", quick=True),
}


def _library_configs() -> set[type]:
    found, todo = set(), list(JsonConfig.__subclasses__())
    while todo:
        cls = todo.pop()
        todo.extend(cls.__subclasses__())
        if cls.__module__.startswith("mbrl_gym."):
            found.add(cls)
    return found


def test_every_library_config_is_covered_here_and_keeps_its_checks_in_validate():
    assert mbrl_gym.demo and mbrl_gym.evaluation.runner and mbrl_gym.experiments.config  # all imported
    assert _library_configs() == set(VALID)
    for cls in VALID:
        # A __post_init__ of its own would skip the base class's type checks.
        assert "__post_init__" not in cls.__dict__, cls


def _plain_type(hint: Any) -> Any:
    """``int`` for ``int`` and ``int | None``; ``(int,)`` for ``tuple[int, ...]``; else None."""
    args = [a for a in typing.get_args(hint) if a is not type(None)]
    if hint in (int, float, bool, str):
        return hint
    if typing.get_origin(hint) is tuple and args and args[0] in (int, str):
        return (args[0],)
    if len(args) == 1 and len(typing.get_args(hint)) == 2:
        return _plain_type(args[0])
    return None


BAD_VALUES = {
    int: [("nan", float("nan")), ("str", "3"), ("bool", True), ("float", 2.5)],
    float: [("nan", float("nan")), ("inf", float("inf")), ("str", "0.5"), ("bool", True)],
    bool: [("int", 1), ("str", "true")],
    str: [("int", 3), ("list", ["a"])],
    (int,): [("element-float", (1, 2.5)), ("element-str", (1, "2")), ("string", "12")],
    (str,): [("element-int", ("cartpole-swingup", 3)), ("string", "cartpole-swingup")],
}


def _cases():
    for cls in VALID:
        hints = typing.get_type_hints(cls)
        for field in dataclasses.fields(cls):
            kind = _plain_type(hints[field.name])
            for label, value in BAD_VALUES.get(kind, []):
                yield pytest.param(cls, field.name, value, id=f"{cls.__name__}.{field.name}-{label}")


CASES = list(_cases())


@pytest.mark.parametrize(("cls", "field", "value"), CASES)
def test_every_real_config_refuses_a_bad_value_naming_the_field(cls, field, value):
    base = VALID[cls]()
    with pytest.raises(ValueError, match=rf"^{cls.__name__}\.{field}(\[\d+\])? must be "):
        base.replace(**{field: value})


def test_the_cases_reach_every_numeric_field():
    fields = {case.id.split("-")[0] for case in CASES}
    assert {"PlannerConfig.n_particles", "PlannerConfig.noise_std", "PlannerConfig.noise_beta"} <= fields
    assert {
        "CollectConfig.snapshot_steps",
        "ExperimentConfig.seeds",
        "Variant.x",
        "EvaluationConfig.n_threads",
    } <= fields
    assert len(fields) > 60


@pytest.mark.parametrize("cls", list(VALID), ids=lambda cls: cls.__name__)
def test_every_real_config_round_trips_through_json(cls, tmp_path):
    config = VALID[cls]()
    config.save(tmp_path / "config.json")
    assert cls.load(tmp_path / "config.json") == config


@pytest.mark.parametrize(
    ("build", "message"),
    [
        (lambda: PlannerConfig(noise_beta=-float("inf")), "PlannerConfig.noise_beta must be a finite number"),
        (lambda: PlannerConfig(n_particles=1), "PlannerConfig.n_particles must be >= 2, got 1"),
        (lambda: TrainingConfig(seed=-1), "TrainingConfig.seed must be >= 0, got -1"),
        (lambda: TrainingConfig(batch_size=0), "TrainingConfig.batch_size must be >= 1, got 0"),
        (lambda: TrainingConfig(grad_clip=-1.0), "TrainingConfig.grad_clip must be >= 0, got -1.0"),
        (lambda: TrainingConfig(schedule_steps=0), r"TrainingConfig.schedule_steps must be >= 1"),
        (lambda: ModelConfig(n_members=0), "ModelConfig.n_members must be >= 1, got 0"),
        (lambda: ModelConfig(hidden_sizes=()), "ModelConfig.hidden_sizes must list at least one layer width"),
        (lambda: EvaluationConfig(task="cartpole-swingup", episodes=0), "EvaluationConfig.episodes must be >= 1"),
        (lambda: EvaluationConfig(task="cartpole-swingup", n_threads=0), "EvaluationConfig.n_threads must be >= 1"),
        (lambda: EvaluationConfig(task="cartpole-swingup", seed=-2), "EvaluationConfig.seed must be >= 0"),
        (lambda: EvaluationConfig(task="cartpole-swingup", control_dt=0), "EvaluationConfig.control_dt must be a pos"),
        (lambda: EvaluationConfig(task="cartpole-swing"), "unknown task 'cartpole-swing'"),
        (lambda: CollectConfig(task="cartpole-swingup", seed=-1), "CollectConfig.seed must be >= 0"),
        (lambda: CollectConfig(task="cartpole-swingup", time_limit_s=0.0), "CollectConfig.time_limit_s must be a pos"),
        (lambda: CollectConfig(task="cartpole-swingup", first_snapshot=0), "CollectConfig.first_snapshot must be"),
        (lambda: DemoConfig(max_rounds=0), "DemoConfig.max_rounds must be >= 1"),
        (lambda: AgentConfig(task="cartpole-swingup", validation_every=1), "AgentConfig.validation_every must be >= 2"),
        (lambda: AgentConfig(task="cartpole-swing"), "unknown task 'cartpole-swing'"),
        (lambda: DemoConfig(episode_s=0.0), "DemoConfig.episode_s must be a positive number"),
        (lambda: DemoConfig(task="cartpole-swing"), "unknown task 'cartpole-swing'"),
        (lambda: Variant(label="v", evaluation_overrides={"episodes": 0}), "variant 'v'.*EvaluationConfig.episodes"),
        (lambda: Variant(label="v", snapshots=(1, -1)), "snapshots must be non-negative"),
    ],
)
def test_range_checks_of_the_real_configs(build, message):
    with pytest.raises(ValueError, match=message):
        build()


def test_numpy_numbers_are_accepted_where_they_fit():
    planner = PlannerConfig(n_particles=np.int64(50), noise_std=np.float32(0.25), horizon_s=1)
    assert (type(planner.n_particles), type(planner.noise_std), type(planner.horizon_s)) == (int, float, float)
    assert TrainingConfig(seed=np.int64(7)).seed == 7


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--n-particles", "1"], "PlannerConfig.n_particles must be >= 2, got 1"),
        (["--seed", "-1"], "EvaluationConfig.seed must be >= 0, got -1"),
        (["--threads", "0"], "EvaluationConfig.n_threads must be >= 1, got 0"),
        (["--time-limit-s", "nan"], "EvaluationConfig.time_limit_s must be a finite number or None, got nan"),
    ],
)
def test_the_cli_reports_a_bad_config_in_one_line_with_status_2(argv, message, tmp_path, capsys):
    out = tmp_path / "run"
    status = cli.main(["evaluate", "--task", "cartpole-swingup", "--out", str(out), "--no-progress", *argv])
    err = capsys.readouterr().err
    assert status == 2 and err == f"mbrl-gym evaluate: error: {message}\n"
    assert not out.exists()
