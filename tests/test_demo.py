import json

from mbrl_gym.demo import DemoConfig, run_demo


def test_quick_demo_runs_the_whole_pipeline_and_resumes(tmp_path, capsys):
    out = tmp_path / "demo"
    summary = run_demo(DemoConfig.quick(), out, progress=False)
    for name in ["summary.json", "scores.png", "open_loop.png", "model/model.pt", "evaluate-true/summary.json"]:
        assert (out / name).exists(), name
    learned = json.loads((out / "evaluate-learned" / "summary.json").read_text())
    true = json.loads((out / "evaluate-true" / "summary.json").read_text())
    assert learned["model"].endswith("model") and true["model"] == "true"
    assert summary["ratio_learned_to_true"] == learned["task_score"]["mean"] / true["task_score"]["mean"]
    assert len(summary["dataset_snapshot_scores"]) == 2
    table = capsys.readouterr().out
    assert "CEM-MPC, learned model" in table and f"{true['task_score']['mean']:7.1f}" in table
    # A second run finds every stage done: same numbers, nothing retrained or replanned.
    stamps = {p: p.stat().st_mtime_ns for p in [out / "model" / "model.pt", out / "evaluate-true" / "episodes.jsonl"]}
    again = run_demo(DemoConfig.quick(), out, progress=False)
    assert again["learned"] == summary["learned"] and again["true"] == summary["true"]
    assert {p: p.stat().st_mtime_ns for p in stamps} == stamps
