import json

from mbrl_gym.cli import main


def test_envs_lists_every_task_as_json(capsys):
    assert main(["envs", "--json", "--domain", "walker"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["id"] for r in rows] == ["mbrl_gym/walker-stand-v0", "mbrl_gym/walker-walk-v0", "mbrl_gym/walker-run-v0"]
    walk = rows[1]
    assert (walk["obs"], walk["act"], walk["steps"], walk["batched_reward"]) == (24, 6, 1000, "approx")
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
    ]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "cartpole-swingup (true model), 1 episodes" in out
    assert (tmp_path / "ev" / "summary.json").exists()


def test_errors_exit_with_code_2(capsys):
    assert main(["evaluate", "--task", "not-a-task", "--no-progress"]) == 2
    assert "unknown task" in capsys.readouterr().err
