import json

import numpy as np
import pytest

from mbrl_gym.common.stats import percentiles
from mbrl_gym.evaluation import EvaluationConfig, evaluate, summarize
from mbrl_gym.evaluation.episodes import EpisodeResult
from mbrl_gym.planning import planner_preset

PLANNER = planner_preset("cartpole-swingup", n_particles=20, horizon_s=0.3, point_dt=0.1)


def small(**kw):
    return EvaluationConfig(**{"task": "cartpole-swingup", "episodes": 2, "time_limit_s": 0.2, **kw})


def test_evaluate_writes_results_and_resumes(tmp_path):
    out = tmp_path / "run"
    summary = evaluate(small(), PLANNER, out_dir=out, progress=False)
    assert summary["episodes"] == 2 and summary["task"] == "cartpole-swingup"
    for name in ["config.json", "episodes.jsonl", "episodes.csv", "summary.json", "reward_discrepancy.png"]:
        assert (out / name).exists(), name
    lines = (out / "episodes.jsonl").read_text().splitlines()
    assert [json.loads(x)["seed"] for x in lines] == [0, 1]
    assert all(json.loads(x)["steps"] == 20 for x in lines)  # 0.2 s at the preset's 0.01 s control step
    # A rerun with more episodes keeps the finished ones (byte for byte) and adds the rest.
    evaluate(small(episodes=3), PLANNER, out_dir=out, progress=False)
    again = (out / "episodes.jsonl").read_text().splitlines()
    assert again[:2] == lines and len(again) == 3
    with pytest.raises(ValueError, match="another config"):
        evaluate(small(seed=5), PLANNER, out_dir=out, progress=False)


def test_corrupt_episode_log_is_a_clear_error(tmp_path):
    out = tmp_path / "run"
    evaluate(small(episodes=1), PLANNER, out_dir=out, progress=False)
    with open(out / "episodes.jsonl", "a") as handle:
        handle.write("{not json\n")
    with pytest.raises(ValueError, match="episodes.jsonl:2"):
        evaluate(small(episodes=1), PLANNER, out_dir=out, progress=False)


def test_unknown_model_and_task_are_clear_errors():
    with pytest.raises(FileNotFoundError, match="no such checkpoint"):
        evaluate(small(model="nope.pt"), PLANNER, progress=False)
    with pytest.raises(ValueError, match="unknown task"):
        evaluate(small(task="cartpole-swing"), PLANNER, progress=False)


def test_summary_statistics():
    results = [
        EpisodeResult(seed=i, score=s, task_score=s / 2, steps=10, wall_s=1.0, replan_time_s=0.1)
        for i, s in enumerate([100.0, 200.0, 300.0, 400.0, 500.0])
    ]
    summary = summarize(results)
    assert summary["score"]["mean"] == 300.0
    assert summary["score"]["p20"] == pytest.approx(np.percentile([100, 200, 300, 400, 500], 20))
    assert summary["task_score"]["max"] == 250.0
    assert percentiles([1.0])["p80"] == 1.0
    with pytest.raises(ValueError):
        summarize([])


def _saved_cartpole_model(path, seed=0):
    import torch

    from mbrl_gym.models import DynamicsEnsemble, ModelConfig, save_model

    torch.manual_seed(seed)
    model = DynamicsEnsemble(ModelConfig(hidden_sizes=(16,), n_members=2, dt=0.01), 5, 1)
    obs = torch.randn(100, 5)
    model.fit_statistics(obs, torch.rand(100, 1) * 2 - 1, obs + 0.01 * torch.randn(100, 5))
    save_model(model, path / "model.pt", {"task": "cartpole-swingup"})
    return model


def test_evaluate_with_a_learned_model_records_it_and_refuses_a_changed_one(tmp_path):
    _saved_cartpole_model(tmp_path / "model")
    out = tmp_path / "run"
    summary = evaluate(small(model=str(tmp_path / "model"), episodes=1), PLANNER, out_dir=out, progress=False)
    assert summary["model"] == str(tmp_path / "model") and summary["episodes"] == 1
    record = json.loads((out / "config.json").read_text())["learned_model"]
    assert record["path"].endswith("model.pt") and len(record["sha256_16"]) == 16
    # The policy planned with the model: its predicted rewards are the model's, not the simulator's.
    episode = json.loads((out / "episodes.jsonl").read_text().splitlines()[0])
    assert episode["steps"] == 20 and max(abs(d) for d in episode["reward_discrepancy"]) > 1e-6
    _saved_cartpole_model(tmp_path / "model", seed=1)  # retrained in place
    with pytest.raises(ValueError, match="another config"):
        evaluate(small(model=str(tmp_path / "model"), episodes=1), PLANNER, out_dir=out, progress=False)
