import pytest

from mbrl_gym.experiments import expand, get_experiment


@pytest.mark.parametrize(
    ("name", "runs", "trains", "datasets"),
    [
        ("det-vs-sto", 5 * 3 * 5, 5 * 2 * 5, 5),  # 5 tasks x (det, sto, true) x 5 seeds
        ("replan-interval", 4 * 12 * 5, 4 * 2 * 5, 4),  # one model per kind and seed serves all 4 intervals
        ("task-transfer", 3 * 7 * 5, 3 * 2 * 5, 3),  # models trained on one walker task plan on all three
        ("ensemble-size", 4 * 8 * 5, 4 * 8 * 5, 4),
    ],
)
def test_full_expansion_counts(name, runs, trains, datasets, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # the default dataset folders resolve under runs/collect here
    plan = expand(get_experiment(name), tmp_path / "out")
    assert (len(plan.runs), len(plan.trains), len(plan.datasets)) == (runs, trains, datasets)
    assert len({r.run_id for r in plan.runs}) == runs
    assert all(d.source == "default" and d.path.endswith("-sac-seed0") for d in plan.datasets.values())


def test_quick_expansion_shares_models_and_keeps_true_runs_model_free(tmp_path):
    plan = expand(get_experiment("replan-interval", quick=True), tmp_path)
    assert len(plan.runs) == 12 and len(plan.trains) == 2 and len(plan.datasets) == 1
    true_runs = [r for r in plan.runs if not r.variant.learned]
    assert len(true_runs) == 4 and all(r.train is None and r.evaluation["model"] == "true" for r in true_runs)
    assert {r.planner["replan_interval_s"] for r in true_runs} == {0.01, 0.02, 0.04, 0.08}
    assert all(r.evaluation["control_dt"] == 0.01 for r in plan.runs)


def test_transfer_trains_on_the_other_tasks_data(tmp_path):
    plan = expand(get_experiment("task-transfer", quick=True), tmp_path)
    run = next(r for r in plan.runs if r.task == "walker-walk" and r.variant.train_task == "walker-run")
    assert plan.datasets[run.dataset].task == "walker-run" and run.evaluation["task"] == "walker-walk"


def test_time_steps_only_where_the_data_step_divides_them(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    plan = expand(get_experiment("time-step"), tmp_path / "out")
    dts = {(r.task, plan.trains[r.train].model["dt"]) for r in plan.runs}
    assert ("walker-walk", 0.005) in dts and ("cartpole-swingup", 0.005) not in dts
    assert ("cartpole-swingup", 0.025) not in dts and ("walker-walk", 0.025) in dts


def test_precedence_preset_then_experiment_then_variant(tmp_path):
    plan = expand(get_experiment("ensemble-size", quick=True), tmp_path)
    train = next(t for t in plan.trains.values() if t.kind == "deterministic" and t.model["n_members"] == 10)
    assert train.model["hidden_sizes"] == [16, 16]  # the quick size
    assert train.training["multi_step_horizon"] == 20  # Table 1, cartpole deterministic
    assert train.training["n_updates"] == 20 and train.training["seed"] == 0


def test_given_dataset_must_exist(tmp_path):
    config = get_experiment("det-vs-sto", quick=True, datasets={"cartpole-swingup": str(tmp_path / "missing")})
    with pytest.raises(FileNotFoundError, match="missing"):
        expand(config, tmp_path)


def test_a_stated_size_between_quick_and_full(tmp_path):
    """The multi-step study at a reduced size: the size reaches every model and evaluation, the variants' H stays."""
    sized = get_experiment(
        "multi-step",
        tasks=["ball_in_cup-catch"],
        seeds=[0, 1, 2],
        episodes=2,
        time_limit_s=10.0,
        model_overrides={"hidden_sizes": (64, 64)},
        training_overrides={"n_updates": 5000, "eval_every": 1000},
    )
    assert sized.quick is False and sized.episodes == 2 and sized.time_limit_s == 10.0
    plan = expand(sized, tmp_path / "out")
    assert len(plan.runs) == 5 * 3 and len(plan.trains) == 5 * 3  # H in {1, 3, 5, 10, 20} x 3 seeds
    horizons = sorted({t.training["multi_step_horizon"] for t in plan.trains.values()})
    assert horizons == [1, 3, 5, 10, 20]
    for train in plan.trains.values():
        assert train.model["hidden_sizes"] == [64, 64] and train.model["dt"] == 0.04  # Table 1's step kept
        assert train.training["n_updates"] == 5000 and train.training["eval_every"] == 1000
    assert {(r.evaluation["episodes"], r.evaluation["time_limit_s"]) for r in plan.runs} == {(2, 10.0)}
    # Another size is another model: a rerun at a new size cannot pick up the old size's checkpoints.
    full = expand(get_experiment("multi-step", tasks=["ball_in_cup-catch"], seeds=[0, 1, 2]), tmp_path / "out")
    assert not set(full.trains) & set(plan.trains)
    assert {r.run_id for r in full.runs} == {r.run_id for r in plan.runs}
    assert not {r.config_hash for r in full.runs} & {r.config_hash for r in plan.runs}


def test_a_stated_size_is_checked_like_the_study():
    with pytest.raises(ValueError, match="episodes must be a positive integer"):
        get_experiment("multi-step", episodes=0)
    with pytest.raises(ValueError, match="n_updates must be >= 1"):
        get_experiment("multi-step", training_overrides={"n_updates": 0})
    with pytest.raises(ValueError, match="hidden_size"):
        get_experiment("multi-step", model_overrides={"hidden_size": (64,)})
