"""The warm-start benchmark continues a trained model on its own data: every arm starts from the model's own
held-out error, and each arm's training config is the saved model's with only the arm's fields changed."""

import importlib.util
import json
import sys
from pathlib import Path

import pytest

from mbrl_gym.data import collect
from mbrl_gym.data.loader import load_episodes
from mbrl_gym.models import Trajectories, evaluate_model, load_model
from mbrl_gym.models.fit import train_from_dataset
from tests.data.conftest import tiny_config

_PATH = Path(__file__).resolve().parents[2] / "benchmarks" / "warm_start_benchmark.py"
_SPEC = importlib.util.spec_from_file_location("warm_start_benchmark", _PATH)
bench = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(bench)


def test_every_arm_starts_from_the_models_own_held_out_error(tmp_path, monkeypatch, capsys):
    config = tiny_config(time_limit_s=1.0, log_transitions=False)  # 20-step episodes: 0.5 s windows fit
    collect(config, tmp_path / "data", progress=False, log=None)
    train_from_dataset(
        tmp_path / "data",
        out_dir=tmp_path / "model",
        model_overrides={"hidden_sizes": (16, 16), "n_members": 2, "dt": 0.05},
        training_overrides={"n_updates": 10, "eval_every": 10, "batch_size": 16, "multi_step_horizon": 2},
        progress=False,
    )
    out = tmp_path / "bench.json"
    argv = ["bench", "--dataset", str(tmp_path / "data"), "--model", str(tmp_path / "model"), "--updates", "4"]
    argv += ["--eval-every", "2", "--arms", "0:0", "2:0.9", "--json", str(out)]
    monkeypatch.setattr(sys, "argv", argv)
    bench.main()
    histories = json.loads(out.read_text())["histories"]
    assert [r["update"] for r in histories["0:0"]] == [0, 2, 4] == [r["update"] for r in histories["2:0.9"]]
    model, _ = load_model(tmp_path / "model")
    test = Trajectories.from_episodes(load_episodes(tmp_path / "data").split()[1])
    start = evaluate_model(model, test, 0.5, seed=0)["trajectory_mse"]  # the saved config's horizon and seed
    assert histories["0:0"][0]["trajectory_mse"] == pytest.approx(start, rel=1e-5)
    assert histories["2:0.9"][0]["trajectory_mse"] == pytest.approx(start, rel=1e-5)
    assert histories["0:0"][1]["trajectory_mse"] != histories["2:0.9"][1]["trajectory_mse"]
    printed = capsys.readouterr().out
    assert "| update | warm-up 0, averaging 0.0 | warm-up 2, averaging 0.9 |" in printed
    monkeypatch.setattr(sys, "argv", [*argv[:-5], "--arms", "fast"])
    with pytest.raises(SystemExit, match="--arms takes WARMUP:AVERAGING"):
        bench.main()
