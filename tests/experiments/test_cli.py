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
