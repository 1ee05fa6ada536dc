import pytest

from mbrl_gym.cli import main


def test_list_and_unknown_name(capsys):
    assert main(["experiment", "--list"]) == 0
    listed = capsys.readouterr().out
    assert "det-vs-sto" in listed and "Table 2" in listed
    assert main(["experiment", "nope", "--quick"]) == 2
    assert "experiments are det-vs-sto" in capsys.readouterr().err
    assert main(["experiment", "det-vs-sto", "--dataset", "cartpole-swingup"]) == 2
    assert "TASK=PATH" in capsys.readouterr().err


def test_experiment_and_report_commands(quick_results, capsys):
    _, out, _ = quick_results
    assert main(["experiment", "det-vs-sto", "--quick", "--out", str(out), "--no-progress", "--threads", "1"]) == 0
    printed = capsys.readouterr().out
    assert "0 runs finished, 3 already done" in printed and "| det |" in printed
    assert main(["report", str(out)]) == 0
    assert "Normalised reward" in capsys.readouterr().out
    assert main(["report", str(out / "nothing")]) == 2


def test_size_options_reach_the_study(monkeypatch, tmp_path, capsys):
    """--episodes, --time-limit-s, --updates, --eval-every and --hidden become the experiment's config."""
    import mbrl_gym.experiments as experiments

    seen = {}

    def capture(config, out, **kwargs):
        seen["config"] = config
        raise SystemExit(0)  # stop before anything runs

    monkeypatch.setattr(experiments, "run_experiment", capture)
    argv = ["experiment", "multi-step", "--tasks", "ball_in_cup-catch", "--out", str(tmp_path / "r")]
    argv += ["--episodes", "2", "--time-limit-s", "10", "--updates", "5000", "--eval-every", "500", "--hidden", "64"]
    with pytest.raises(SystemExit):
        main(argv)
    config = seen["config"]
    assert config.episodes == 2 and config.time_limit_s == 10.0
    assert config.training_overrides == {"n_updates": 5000, "eval_every": 500}
    assert config.model_overrides == {"hidden_sizes": [64]}
    assert main(["experiment", "multi-step", "--updates", "0", "--out", str(tmp_path / "bad")]) == 2
    assert "n_updates must be >= 1" in capsys.readouterr().err
