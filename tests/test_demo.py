import json

import torch

from mbrl_gym.demo import DemoConfig, format_table, run_demo


def test_quick_demo_runs_the_whole_pipeline_and_resumes(tmp_path, capsys):
    out = tmp_path / "demo"
    config = DemoConfig.quick(target_ratio=1.5)  # unreachable: the loop runs all its rounds
    summary = run_demo(config, out, progress=False)
    for name in ["summary.json", "scores.png", "evaluate-true/summary.json", "agent/scores.png"]:
        assert (out / name).exists(), name
    true = json.loads((out / "evaluate-true" / "summary.json").read_text())
    assert true["model"] == "true"
    # The agent started from the dataset's episodes, then planned one episode per round.
    agent_state = json.loads((out / "agent" / "agent_state.json").read_text())
    # Rounds 0 and 1 trained the models of the two MPC episodes; none is trained after the last episode.
    assert [r["round"] for r in agent_state["rounds"]] == [0, 1]
    assert len(summary["rounds"]) == config.max_rounds == 2
    episode_files = sorted((out / "agent" / "episodes").glob("*.npz"))
    assert len(episode_files) == 2 * 2 + 2  # 2 snapshots x 2 episodes of SAC data, then 2 MPC episodes
    assert summary["ratio_learned_to_true"] == summary["rounds"][-1]["task_score"] / true["task_score"]["mean"]
    assert len(summary["dataset_snapshot_scores"]) == 2
    table = capsys.readouterr().out
    assert "offline model (dataset only)" in table and "loop, + 1 own episode" in table
    assert f"{true['task_score']['mean']:7.1f}" in table
    # A second run finds every stage done: same numbers, nothing retrained or replanned.
    stamps = {p: p.stat().st_mtime_ns for p in [*episode_files, out / "evaluate-true" / "episodes.jsonl"]}
    again = run_demo(config, out, progress=False)
    assert again["rounds"] == summary["rounds"] and again["true"] == summary["true"]
    assert {p: p.stat().st_mtime_ns for p in stamps} == stamps
    assert format_table(again, config) in capsys.readouterr().out


def test_the_loop_stops_once_the_target_is_reached(tmp_path):
    summary = run_demo(DemoConfig.quick(target_ratio=1e-9, max_rounds=3), tmp_path / "demo", progress=False)
    assert len(summary["rounds"]) == 1  # the offline model's episode already scores above ~0


def test_the_true_model_stage_beside_the_collection_equals_it_run_in_this_process(tmp_path, monkeypatch):
    import mbrl_gym.common.threads
    from mbrl_gym.demo import _TrueModelStage, demo_planner

    monkeypatch.setattr(torch, "get_num_threads", lambda: 1)  # the stage's threads: 1, as the thread policy gives
    config = DemoConfig.quick()
    planner = demo_planner(config)
    beside = _TrueModelStage(config, planner, tmp_path / "beside", progress=False)
    assert beside.parallel == (mbrl_gym.common.threads.available_cores() >= 2)
    summary, seconds = beside.result()
    assert seconds > 0 and summary["model"] == "true"
    with monkeypatch.context() as one_core:  # no room for a second process
        one_core.setattr(mbrl_gym.common.threads, "available_cores", lambda: 1)
        inline = _TrueModelStage(config, planner, tmp_path / "inline", progress=False)
        assert not inline.parallel
        assert inline.result()[0]["task_score"] == summary["task_score"]
    # Stopped while it plans (the demo failed or was interrupted while collecting): a rerun resumes the folder.
    stopped = _TrueModelStage(config, planner, tmp_path / "stopped", progress=False)
    stopped.close()
    assert (
        _TrueModelStage(config, planner, tmp_path / "stopped", progress=False).result()[0]["task_score"]
        == (summary["task_score"])
    )


def test_the_demo_takes_two_threads_where_there_are_two_cores_unless_told(monkeypatch):
    import mbrl_gym.common.threads
    from mbrl_gym.demo import default_demo_threads

    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    for cores, threads in [(1, 1), (2, 2), (16, 2)]:
        monkeypatch.setattr(mbrl_gym.common.threads, "available_cores", lambda cores=cores: cores)
        assert default_demo_threads() == threads
    monkeypatch.setenv("OMP_NUM_THREADS", "3")
    assert default_demo_threads() == 3
