import json

import pytest

from mbrl_gym.cli import main


def test_envs_lists_every_task_as_json(capsys):
    assert main(["envs", "--json", "--domain", "walker"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["id"] for r in rows] == ["mbrl_gym/walker-stand-v0", "mbrl_gym/walker-walk-v0", "mbrl_gym/walker-run-v0"]
    walk = rows[1]
    assert (walk["obs"], walk["act"], walk["steps"], walk["batched_reward"]) == (24, 6, 1000, "exact")
    assert abs(walk["control_dt"] - 0.025) < 1e-12


def test_evaluate_command_prints_scores(tmp_path, capsys):
    args = [
        "evaluate",
        "--task",
        "cartpole-swingup",
        "--episodes",
        "1",
        "--time-limit-s",
        "0.1",
        "--n-particles",
        "10",
        "--out",
        str(tmp_path / "ev"),
        "--no-progress",
        "--threads",
        "1",
    ]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "cartpole-swingup (true model), 1 episodes" in out
    assert (tmp_path / "ev" / "summary.json").exists()
    assert json.loads((tmp_path / "ev" / "config.json").read_text())["planner"]["argmax"]
    elite = [*args[:-4], str(tmp_path / "elite"), "--no-progress", "--threads", "1", "--elite-mean"]
    assert main(elite) == 0
    assert json.loads((tmp_path / "elite" / "config.json").read_text())["planner"]["argmax"] is False


def test_errors_exit_with_code_2(capsys):
    assert main(["evaluate", "--task", "not-a-task", "--no-progress"]) == 2
    assert "unknown task" in capsys.readouterr().err


def test_a_task_without_a_preset_runs_collect_train_evaluate_with_no_step_flags(tmp_path, capsys):
    """pendulum-swingup has no Table 1 preset; dm_control steps it every 0.02 s. The model's step follows the
    dataset's control step and the evaluation's environment follows the model's data step."""
    tiny = json.dumps({"learning_starts": 20, "batch_size": 16, "policy_kwargs": {"net_arch": [16, 16]}})
    fast = ["--no-progress", "--threads", "1"]
    collect = ["collect", "--task", "pendulum-swingup", "--timesteps", "40", "--snapshots", "2"]
    collect += ["--episodes-per-snapshot", "2", "--time-limit-s", "0.4", "--hyperparams", tiny]
    assert main([*collect, "--out", str(tmp_path / "data"), *fast]) == 0
    train = ["train-model", "--dataset", str(tmp_path / "data"), "--updates", "10", "--eval-every", "10"]
    train += ["--members", "2", "--hidden", "16", "--horizon", "2"]
    assert main([*train, "--out", str(tmp_path / "model"), *fast]) == 0
    meta = json.loads((tmp_path / "model" / "model.json").read_text())  # the checkpoint's readable metadata
    assert meta["model_config"]["dt"] == pytest.approx(0.02) and meta["meta"]["action_substeps"] == 1
    assert "position_limits" not in meta["model_config"] and "unit_pairs" not in meta["model_config"]
    assert (
        main(
            [
                *train,
                "--unit-pairs",
                "--lr-warmup",
                "5",
                "--weight-averaging",
                "0.9",
                "--out",
                str(tmp_path / "paired"),
                *fast,
            ]
        )
        == 0
    )
    paired = json.loads((tmp_path / "paired" / "model.json").read_text())
    assert paired["model_config"]["unit_pairs"] == [[0, 1]]  # the pendulum's (cos, sin)
    assert (
        paired["meta"]["training_config"]["warmup_updates"] == 5
        and paired["meta"]["training_config"]["weight_averaging"] == 0.9
        and "warmup_updates" not in meta["meta"]["training_config"]
    )
    # The pendulum is observed by (cos, sin): no limited joint to clip, said before anything is trained.
    assert main([*train, "--clip-limits", "--out", str(tmp_path / "clipped"), *fast]) == 2
    assert "pendulum-swingup observes no limited joint's position to clip" in capsys.readouterr().err
    assert not (tmp_path / "clipped" / "model.pt").exists()
    evaluate = ["evaluate", "--task", "pendulum-swingup", "--model", str(tmp_path / "model"), "--episodes", "1"]
    evaluate += ["--time-limit-s", "0.1", "--n-particles", "10"]
    assert main([*evaluate, "--out", str(tmp_path / "ev"), *fast]) == 0
    record = json.loads((tmp_path / "ev" / "config.json").read_text())
    assert record["env_kwargs"]["control_timestep"] == pytest.approx(0.02)
    assert json.loads((tmp_path / "ev" / "episodes.jsonl").read_text())["steps"] == 5  # 0.1 s at 0.02 s
    assert "pendulum-swingup (" in capsys.readouterr().out


def test_evaluate_plans_with_a_reward_option_and_refuses_one_the_reward_lacks(tmp_path, capsys):
    args = ["evaluate", "--task", "finger-spin", "--episodes", "1", "--time-limit-s", "0.03", "--n-particles", "10"]
    args += ["--no-progress", "--threads", "1", "--reward-option", "spin_velocity=20", "--out", str(tmp_path / "ev")]
    assert main(args) == 0
    assert json.loads((tmp_path / "ev" / "config.json").read_text())["planner"]["reward_options"] == {
        "spin_velocity": 20.0
    }
    assert main([*args[:-1], str(tmp_path / "bad"), "--reward-option", "speed=3"]) == 2
    assert "takes no option(s) ['speed']" in capsys.readouterr().err
    with pytest.raises(SystemExit, match="2"):  # argparse's own exit, for a malformed flag
        main([*args[:-1], str(tmp_path / "bad"), "--reward-option", "speed"])
    assert "expected NAME=NUMBER" in capsys.readouterr().err
