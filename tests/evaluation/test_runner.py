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
    with pytest.raises(ValueError, match="only the true model"):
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
