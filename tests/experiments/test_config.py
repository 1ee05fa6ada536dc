import json

import pytest

from mbrl_gym.experiments import ExperimentConfig, Variant, experiment_names, get_experiment


@pytest.mark.parametrize("quick", [True, False])
@pytest.mark.parametrize("name", experiment_names())
def test_every_experiment_round_trips_through_json(name, quick):
    config = get_experiment(name, quick=quick)
    again = ExperimentConfig.from_dict(json.loads(config.to_json()))
    assert again == config
    assert again.to_dict() == config.to_dict()
    assert config.quick is quick and config.paper_ref


def test_unknown_experiment_lists_the_names():
    with pytest.raises(ValueError, match="unknown experiment 'nope'.*det-vs-sto.*time-step"):
        get_experiment("nope")


@pytest.mark.parametrize(
    ("changes", "match"),
    [
        ({"model_overrides": {"n_member": 3}}, r"variant 'v'.*n_member"),
        ({"training_overrides": {"horizon_schedule": "cubic"}}, r"variant 'v'.*horizon_schedule"),
        ({"planner_overrides": {"n_particles": 1}}, r"variant 'v'.*n_particles"),
        ({"evaluation_overrides": {"episode": 2}}, r"variant 'v'.*episode"),
        ({"model": "bayesian"}, r"variant 'v'.*model must be one of"),
        ({"model": "true", "training_overrides": {"n_updates": 3}}, "true model takes no"),
        ({"model_overrides": {"kind": "stochastic"}}, r"model=\.\.\."),
        ({"train_task": "walker-wal"}, "walker-wal"),
    ],
)
def test_bad_variant_names_the_problem(changes, match):
    with pytest.raises(ValueError, match=match):
        Variant(label="v", **changes)


def test_bad_experiment_settings_name_the_problem():
    base = get_experiment("det-vs-sto", quick=True)
    with pytest.raises(ValueError, match="labels must be unique"):
        base.replace(variants=(Variant(label="a"), Variant(label="a")))
    with pytest.raises(ValueError, match="total_timestep"):
        base.replace(collect={"total_timestep": 10})
    with pytest.raises(ValueError, match="may not set"):
        base.replace(collect={"task": "finger-spin"})
    with pytest.raises(ValueError, match="unknown task"):
        base.replace(tasks=("cartpole-swing",))
    with pytest.raises(ValueError, match="seeds"):
        base.replace(seeds=(0, 0))
    with pytest.raises(ValueError, match="training_overrides.*batch_siz"):
        base.replace(training_overrides={"batch_siz": 3})
    with pytest.raises(ValueError, match="no variant applies"):
        base.replace(variants=(Variant(label="a", tasks=("finger-spin",)),))


def test_quick_and_full_sizes_follow_the_paper():
    full = get_experiment("ensemble-size")
    assert full.seeds == (0, 1, 2, 3, 4)  # five seeds in every figure
    assert full.collect["n_snapshots"] * full.collect["episodes_per_snapshot"] == 500  # Sec. 4.1
    assert full.default_dataset_dir == "runs/collect/{task}-sac-seed0"
    assert sorted({v.x for v in full.variants}) == [1, 3, 5, 10]
    assert full.collect_config("walker-walk").control_dt == 0.005
    quick = get_experiment("ensemble-size", quick=True)
    assert quick.training_overrides["n_updates"] == 20 and quick.time_limit_s == 0.2
    assert quick.collect_config("cartpole-swingup").total_timesteps == 200
    narrowed = get_experiment("multi-step", quick=True, tasks=["finger-spin"], seeds=[3, 4])
    assert narrowed.tasks == ("finger-spin",) and narrowed.seeds == (3, 4)
    assert narrowed.collect_config("finger-spin").control_dt == 0.01
