"""Training from a collected dataset, through the library call and the CLI."""

import pytest

from mbrl_gym.cli import main
from mbrl_gym.data import CollectConfig, collect
from mbrl_gym.models import load_model
from mbrl_gym.models.fit import train_from_dataset

SMALL_MODEL = {"hidden_sizes": (16, 16), "n_members": 2, "dt": 0.05}
SMALL_TRAINING = {"n_updates": 20, "eval_every": 10, "batch_size": 16, "multi_step_horizon": 2}


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    config = CollectConfig(
        task="cartpole-swingup",
        algo="sac",
        total_timesteps=120,
        n_snapshots=2,
        episodes_per_snapshot=3,
        control_dt=0.05,
        time_limit_s=1.0,
        seed=0,
        hyperparams={"learning_starts": 40, "batch_size": 16, "policy_kwargs": {"net_arch": [16, 16]}},
    )
    out = tmp_path_factory.mktemp("collection") / "run"
    collect(config, out, progress=False, log=None)
    return out


def test_train_from_dataset_writes_a_loadable_model_with_its_task(dataset, tmp_path):
    result = train_from_dataset(
        dataset, out_dir=tmp_path / "m", model_overrides=SMALL_MODEL, training_overrides=SMALL_TRAINING, progress=False
    )
    model, meta = load_model(tmp_path / "m")
    assert meta["task"] == "cartpole-swingup" and meta["data_dt"] == pytest.approx(0.05)
    assert meta["train_episodes"] + meta["test_episodes"] == 6 and meta["snapshots"] == [0, 1]
    assert (model.obs_dim, model.action_dim, model.n_members) == (5, 1, 2)
    assert result.history[-1]["trajectory_steps"] == 10  # 0.5 s at 0.05 s
    assert (tmp_path / "m" / "open_loop.png").read_bytes()[:4] == b"\x89PNG"  # the open-loop check
    only_first = train_from_dataset(
        dataset, snapshots=[0], model_overrides=SMALL_MODEL, training_overrides=SMALL_TRAINING, progress=False
    )
    assert only_first.history


def test_model_step_must_be_a_multiple_of_the_data_step(dataset):
    with pytest.raises(ValueError, match="not a whole multiple"):
        train_from_dataset(
            dataset, model_overrides={**SMALL_MODEL, "dt": 0.01}, training_overrides=SMALL_TRAINING, progress=False
        )


def test_a_table_1_step_the_data_do_not_allow_names_the_steps_they_do(dataset):
    # cartpole's Table 1 model steps every 0.01 s; this dataset records every 0.05 s.
    small = {k: v for k, v in SMALL_MODEL.items() if k != "dt"}
    with pytest.raises(ValueError, match=r"model steps every 0.01 s \(Table 1\).*train-model --dt.*e\.g\. 0\.05 s$"):
        train_from_dataset(dataset, model_overrides=small, training_overrides=SMALL_TRAINING, progress=False)


def test_train_model_command(dataset, tmp_path, capsys):
    args = [
        "train-model",
        "--dataset",
        str(dataset),
        "--out",
        str(tmp_path / "cli"),
        "--updates",
        "10",
        "--eval-every",
        "10",
        "--members",
        "2",
        "--hidden",
        "16",
        "--dt",
        "0.05",
        "--horizon",
        "2",
        "--no-progress",
        "--threads",
        "1",
    ]
    assert main(args) == 0
    assert "trajectory MSE" in capsys.readouterr().out
    assert (tmp_path / "cli" / "model.pt").exists() and (tmp_path / "cli" / "model.json").exists()


def test_an_empty_split_is_a_clear_error(dataset, monkeypatch):
    from mbrl_gym.data.loader import EpisodeDataset

    original = EpisodeDataset.split

    def no_test_episodes(self, *args, **kwargs):  # what 1 episode per snapshot gives
        train, test = original(self, *args, **kwargs)
        return train, test.select([])

    monkeypatch.setattr(EpisodeDataset, "split", no_test_episodes)
    with pytest.raises(ValueError, match="test split is empty .* at least 2 episodes per snapshot"):
        train_from_dataset(dataset, model_overrides=SMALL_MODEL, training_overrides=SMALL_TRAINING, progress=False)


def test_clip_position_limits_gives_the_model_the_tasks_limits(dataset, tmp_path):
    train_from_dataset(
        dataset,
        out_dir=tmp_path / "m",
        model_overrides=SMALL_MODEL,
        training_overrides=SMALL_TRAINING,
        progress=False,
        clip_position_limits=True,
        project_unit_pairs=True,
    )
    model, _ = load_model(tmp_path / "m")
    assert model.config.position_limits == ((0, -1.8, 1.8),)  # the cart's slider
    assert model.config.unit_pairs == ((1, 2),)  # the pole's (cos, sin)


def test_rank_plans_command_ranks_a_trained_model_on_the_collected_states(dataset, tmp_path, capsys):
    import json

    train_from_dataset(
        dataset, out_dir=tmp_path / "m", model_overrides=SMALL_MODEL, training_overrides=SMALL_TRAINING, progress=False
    )
    out = tmp_path / "rank.json"
    args = ["rank-plans", "--model", str(tmp_path / "m"), "--dataset", str(dataset), "--split", "all"]
    assert (
        main([*args, "--states", "3", "--n-particles", "8", "--noise-std", "0.5", "--threads", "1", "--out", str(out)])
        == 0
    )
    printed = capsys.readouterr().out
    assert "rank correlation" in printed and "regret" in printed
    record = json.loads(out.read_text())
    assert record["summary"]["n_states"] == 3 and len(record["states"]) == 3
    assert record["planner"]["n_particles"] == 8 and record["planner"]["noise_std"] == 0.5
    assert all(-1 <= s["spearman"] <= 1 for s in record["states"] if s["spearman"] == s["spearman"])
    assert record["states_from"] == "dataset" and record["split"] == "all"
    # At the states of the model's own planner: no dataset needed.
    own = ["rank-plans", "--model", str(tmp_path / "m"), "--states-from", "model", "--time-limit-s", "0.1"]
    own_args = ["--states", "2", "--n-particles", "8", "--threads", "1", "--around", "taken", "--out", str(out)]
    assert main([*own, *own_args]) == 0
    printed = capsys.readouterr().out
    assert "planned with the learned model (scores" in printed and "drawn around (taken)" in printed
    record = json.loads(out.read_text())
    assert record["states_from"] == "model" and record["time_limit_s"] == 0.1 and len(record["states"]) == 2
    assert record["around"] == "taken" and all(s["true_centre"] == s["true_centre"] for s in record["states"])
    assert main(["rank-plans", "--model", str(tmp_path / "m"), "--threads", "1"]) != 0
    assert "--dataset is needed" in capsys.readouterr().err
    # The planner's objective reaches the ranking: cartpole's reward takes no options, and says so.
    assert main([*args, "--states", "1", "--threads", "1", "--reward-option", "spin_velocity=20"]) != 0
    assert "cartpole-swingup's reward takes no option" in capsys.readouterr().err


@pytest.fixture(scope="module")
def planned(tmp_path_factory):
    """Three 0.5 s cartpole episodes of the true-model planner at the dataset's 0.05 s step, in two folders."""
    from mbrl_gym.evaluation import EvaluationConfig, evaluate
    from mbrl_gym.planning import planner_preset

    planner = planner_preset("cartpole-swingup", n_particles=20, horizon_s=0.3, point_dt=0.1, replan_interval_s=0.05)
    root = tmp_path_factory.mktemp("planned")
    for name, seed, episodes in (("a", 0, 2), ("b", 7, 1)):
        config = EvaluationConfig(
            task="cartpole-swingup", episodes=episodes, seed=seed, time_limit_s=0.5, control_dt=0.05, n_threads=1
        )
        evaluate(config, planner, out_dir=root / name, progress=False)
    return root


def test_added_episodes_take_their_share_of_every_batch_and_of_the_validation(dataset, planned, tmp_path, monkeypatch):
    import numpy as np

    import mbrl_gym.models.data as model_data
    from mbrl_gym.data import load_episodes
    from mbrl_gym.evaluation import evaluation_episodes
    from mbrl_gym.models.data import Trajectories
    from mbrl_gym.models.trainer import evaluate_model

    added = evaluation_episodes(planned / "a", planned / "b")
    samplers = []

    class Spy(model_data.MixedWindowSampler):
        def __init__(self, sources, fractions):
            super().__init__(sources, fractions)
            samplers.append(self)

    monkeypatch.setattr(model_data, "MixedWindowSampler", Spy)
    training = {**SMALL_TRAINING, "batch_size": 20}
    result = train_from_dataset(
        dataset,
        out_dir=tmp_path / "m",
        model_overrides=SMALL_MODEL,
        training_overrides=training,
        progress=False,
        added=added,
        added_share=0.25,
    )
    (sampler,) = samplers
    assert sampler.counts(20) == [15, 5]
    own_train, own_test = load_episodes(dataset).split()
    added_train, added_test = added.split()
    assert len(added_train) + len(added_test) == 3 and len(added_test) >= 1
    # The sources are the dataset's training windows and the added training episodes' (H = 2 at 0.05 s).
    windows = [sum(len(e) - 1 for e in part) for part in (own_train, added_train)]
    assert [len(source) for source in sampler.sources] == windows
    model, meta = load_model(tmp_path / "m")
    assert meta["added"] == {
        "source": added.info.dataset_id,
        "share": 0.25,
        "train_episodes": len(added_train),
        "test_episodes": len(added_test),
    }
    # The data statistics are the pooled training episodes'.
    pooled = np.concatenate([e.observations[:-1] for e in [*own_train, *added_train]])
    np.testing.assert_allclose(model.obs_var.numpy(), pooled.var(0, ddof=1), rtol=1e-4)

    # The kept model's validation is the weighted mean of its errors on the two held-out sets.
    settings = meta["training_config"]

    def held_out(part):
        data = Trajectories.from_episodes(part)
        return evaluate_model(model, data, settings["trajectory_horizon_s"], seed=settings["seed"])

    mixed = 0.75 * held_out(own_test)["trajectory_mse"] + 0.25 * held_out(added_test)["trajectory_mse"]
    assert result.best["trajectory_mse"] == pytest.approx(mixed, rel=1e-5)


def test_added_episodes_drawn_alike_join_the_pooled_windows(dataset, planned):
    from mbrl_gym.evaluation import evaluation_episodes

    result = train_from_dataset(
        dataset,
        model_overrides=SMALL_MODEL,
        training_overrides=SMALL_TRAINING,
        progress=False,
        added=evaluation_episodes(planned / "a"),
    )
    assert result.history


def test_added_episodes_that_do_not_fit_are_refused_by_name(dataset, planned, tmp_path):
    from mbrl_gym.evaluation import EvaluationConfig, evaluate, evaluation_episodes
    from mbrl_gym.planning import planner_preset

    def train(**kw):
        return train_from_dataset(
            dataset, model_overrides=SMALL_MODEL, training_overrides=SMALL_TRAINING, progress=False, **kw
        )

    with pytest.raises(ValueError, match="added_share is the share .* give them"):
        train(added_share=0.5)
    for share in (0.0, 1.0, float("nan")):
        with pytest.raises(ValueError, match="strictly between 0 and 1"):
            train(added=evaluation_episodes(planned / "a"), added_share=share)
    with pytest.raises(ValueError, match=r"the added episodes \(evaluation .*b\) are 1: at least 2"):
        train(added=evaluation_episodes(planned / "b"))
    # Recorded at the planner's 0.01 s, not the dataset's 0.05 s: the model's step fits both, the windows would not.
    planner = planner_preset("cartpole-swingup", n_particles=20, horizon_s=0.3, point_dt=0.1)
    config = EvaluationConfig(task="cartpole-swingup", episodes=2, time_limit_s=0.2, n_threads=1)
    evaluate(config, planner, out_dir=tmp_path / "fine", progress=False)
    with pytest.raises(ValueError, match=r"step every 0.01 s and dataset .* every 0.05 s: .*evaluate --control-dt"):
        train(added=evaluation_episodes(tmp_path / "fine"))


def test_train_model_command_adds_evaluation_episodes(dataset, planned, tmp_path, capsys):
    args = ["train-model", "--dataset", str(dataset), "--out", str(tmp_path / "cli"), "--updates", "10"]
    args += ["--eval-every", "10", "--members", "2", "--hidden", "16", "--dt", "0.05", "--horizon", "2"]
    added = ["--add-episodes", str(planned / "a"), str(planned / "b"), "--added-share", "0.5"]
    assert main([*args, *added, "--no-progress", "--threads", "1"]) == 0
    _, meta = load_model(tmp_path / "cli")
    assert meta["added"]["share"] == 0.5 and meta["added"]["train_episodes"] + meta["added"]["test_episodes"] == 3
    capsys.readouterr()
    assert main([*args[:4], str(tmp_path / "other"), "--added-share", "0.5", "--threads", "1"]) == 2
    assert "--added-share is the share of each batch from --add-episodes" in capsys.readouterr().err
