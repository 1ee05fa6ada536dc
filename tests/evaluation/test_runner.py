import json
import subprocess

import numpy as np
import pytest

from mbrl_gym.common.stats import percentiles
from mbrl_gym.evaluation import EvaluationConfig, episode_trajectories, evaluate, summarize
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
    with pytest.raises(
        ValueError, match=r"holds 3 finished episode\(s\) .* another config \(evaluation\.seed: 0 -> 5\)"
    ):
        evaluate(small(seed=5), PLANNER, out_dir=out, progress=False)
    # Threads change the speed, not the episodes: a rerun with other threads resumes.
    assert evaluate(small(episodes=3, n_threads=1), PLANNER, out_dir=out, progress=False)["episodes"] == 3


def test_a_stopped_evaluation_leaves_the_table_of_its_finished_episodes(tmp_path, monkeypatch):
    import mbrl_gym.evaluation.runner as runner

    play = runner.run_episode

    def stopped_at_seed_1(env, policy, seed, **kwargs):
        if seed == 1:
            raise KeyboardInterrupt
        return play(env, policy, seed, **kwargs)

    monkeypatch.setattr(runner, "run_episode", stopped_at_seed_1)
    with pytest.raises(KeyboardInterrupt):
        evaluate(small(), PLANNER, out_dir=tmp_path / "run", progress=False)
    rows = (tmp_path / "run" / "episodes.csv").read_text().splitlines()
    assert rows[0].startswith("seed,score,task_score") and [r.split(",")[0] for r in rows[1:]] == ["0"]
    assert not (tmp_path / "run" / "summary.json").exists()


def played(out) -> dict[int, tuple]:
    """Each finished episode's outcome by seed (its timing left out)."""
    lines = [json.loads(x) for x in (out / "episodes.jsonl").read_text().splitlines()]
    return {x["seed"]: (x["score"], x["task_score"], x["steps"], x["reward_discrepancy"]) for x in lines}


def test_a_resumed_or_split_evaluation_plays_the_episodes_of_an_uninterrupted_one(tmp_path):
    # 0.5 s episodes, so that the planner's random stream shows in the outcome: with one stream over all
    # episodes (the code before this test) the resumed and split episodes differ from the whole run's.
    config = small(episodes=3, time_limit_s=0.5)
    evaluate(config, PLANNER, out_dir=tmp_path / "whole", progress=False)
    evaluate(config.replace(episodes=1), PLANNER, out_dir=tmp_path / "resumed", progress=False)
    evaluate(config, PLANNER, out_dir=tmp_path / "resumed", progress=False)
    evaluate(config.replace(seed=2, episodes=1), PLANNER, out_dir=tmp_path / "split", progress=False)
    whole = played(tmp_path / "whole")
    assert played(tmp_path / "resumed") == whole
    assert played(tmp_path / "split") == {2: whole[2]}


@pytest.mark.parametrize("model", ["true", "learned"])
def test_episodes_played_by_worker_processes_are_those_of_one_process(tmp_path, model):
    config = small(episodes=3, time_limit_s=0.5)
    if model == "learned":  # each worker loads the model itself
        _saved_cartpole_model(tmp_path / "model")
        config = config.replace(model=str(tmp_path / "model"))
    evaluate(config, PLANNER, out_dir=tmp_path / "one", progress=False)
    # One episode already finished: the workers play the other two and the folder holds all three.
    evaluate(config.replace(episodes=1), PLANNER, out_dir=tmp_path / "two", progress=False)
    summary = evaluate(config.replace(workers=2), PLANNER, out_dir=tmp_path / "two", progress=False)
    assert played(tmp_path / "two") == played(tmp_path / "one")
    assert summary["episodes"] == 3
    assert sorted(episode_trajectories(tmp_path / "two")) == [0, 1, 2]
    # The workers are how fast, not what: a rerun with one process resumes the folder.
    assert "workers" not in json.loads((tmp_path / "one" / "config.json").read_text())["evaluation"]
    assert evaluate(config, PLANNER, out_dir=tmp_path / "two", progress=False) == summary


@pytest.mark.parametrize("workers", [0, -1])
def test_workers_must_be_a_positive_number_of_processes(workers):
    with pytest.raises(ValueError, match="EvaluationConfig.workers must be a positive number of processes"):
        small(workers=workers)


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
    with pytest.raises(
        ValueError, match=r"another config \(learned_model\.sha256_16: '[0-9a-f]{16}' -> '[0-9a-f]{16}'\)"
    ):
        evaluate(small(model=str(tmp_path / "model"), episodes=1), PLANNER, out_dir=out, progress=False)


def test_evaluate_projects_unit_pairs_of_a_learned_model_where_asked(tmp_path):
    _saved_cartpole_model(tmp_path / "model")
    config = small(model=str(tmp_path / "model"), episodes=1, project_unit_pairs=True)
    evaluate(config, PLANNER, out_dir=tmp_path / "run", progress=False)
    assert json.loads((tmp_path / "run" / "config.json").read_text())["evaluation"]["project_unit_pairs"]
    assert "project_unit_pairs" not in small().to_dict()  # earlier folders still resume
    with pytest.raises(ValueError, match="constrains a learned model; the simulator needs none"):
        small(project_unit_pairs=True)


def test_a_folder_without_finished_episodes_may_be_reused_by_another_evaluation(tmp_path, monkeypatch):
    import mbrl_gym.evaluation.runner as runner_module

    def killed(*args, **kwargs):
        raise RuntimeError("killed during the first episode")

    out = tmp_path / "run"
    monkeypatch.setattr(runner_module, "run_episode", killed)
    with pytest.raises(RuntimeError, match="killed"):
        evaluate(small(episodes=1), PLANNER, out_dir=out, progress=False)
    assert (out / "config.json").exists() and not (out / "episodes.jsonl").exists()
    monkeypatch.undo()
    summary = evaluate(small(episodes=1, seed=5), PLANNER, out_dir=out, progress=False)
    assert summary["episodes"] == 1
    assert json.loads((out / "config.json").read_text())["evaluation"]["seed"] == 5
    assert [json.loads(x)["seed"] for x in (out / "episodes.jsonl").read_text().splitlines()] == [5]


def test_a_corrupt_model_leaves_no_folder_and_the_fixed_model_runs_there(tmp_path):
    (tmp_path / "model").mkdir()
    (tmp_path / "model" / "model.pt").write_bytes(b"PK\x03\x04 truncated")
    out = tmp_path / "run"
    config = small(model=str(tmp_path / "model"), episodes=1)
    with pytest.raises(
        ValueError, match=r"model\.pt is not a readable mbrl_gym model checkpoint \(.*\); retrain it"
    ) as error:
        evaluate(config, PLANNER, out_dir=out, progress=False)
    assert "\n" not in str(error.value)
    assert not out.exists()
    _saved_cartpole_model(tmp_path / "model")
    assert evaluate(config, PLANNER, out_dir=out, progress=False)["episodes"] == 1


def test_episodes_without_their_config_are_not_reused(tmp_path):
    out = tmp_path / "run"
    evaluate(small(episodes=1), PLANNER, out_dir=out, progress=False)
    (out / "config.json").unlink()
    with pytest.raises(ValueError, match=r"holds 1 finished episode\(s\) but no config.json"):
        evaluate(small(episodes=1), PLANNER, out_dir=out, progress=False)


def test_a_learned_model_without_a_preset_step_runs_the_env_at_its_data_step(tmp_path):
    import torch

    from mbrl_gym.models import DynamicsEnsemble, ModelConfig, save_model

    # A 0.04 s model learned from 0.02 s data (2 control steps per model step); cartpole's own step is 0.01 s.
    model = DynamicsEnsemble(ModelConfig(hidden_sizes=(8,), n_members=2, dt=0.04), 5, 1)
    obs = torch.randn(50, 5)
    model.fit_statistics(obs, torch.rand(50, 1) * 2 - 1, obs + 0.01 * torch.randn(50, 5))
    save_model(model, tmp_path / "model" / "model.pt", {"task": "cartpole-swingup", "action_substeps": 2})
    planner = PLANNER.replace(replan_interval_s=None, dynamics_dt=None)
    out = tmp_path / "run"
    evaluate(small(model=str(tmp_path / "model"), episodes=1), planner, out_dir=out, progress=False)
    assert json.loads((out / "config.json").read_text())["env_kwargs"]["control_timestep"] == pytest.approx(0.02)
    assert json.loads((out / "episodes.jsonl").read_text())["steps"] == 10  # 0.2 s at 0.02 s


def test_a_corrupt_config_next_to_finished_episodes_is_a_one_line_error(tmp_path):
    out = tmp_path / "run"
    evaluate(small(episodes=1), PLANNER, out_dir=out, progress=False)
    (out / "config.json").write_text("{trunc")
    with pytest.raises(ValueError, match=r"config.json is corrupt \(JSONDecodeError: .*\); delete .* evaluation over"):
        evaluate(small(episodes=1), PLANNER, out_dir=out, progress=False)


def test_finished_episodes_reads_the_folder_by_seed(tmp_path):
    import json

    from mbrl_gym.evaluation import EpisodeResult, finished_episodes

    assert finished_episodes(tmp_path) == []
    records = [
        EpisodeResult(seed=s, score=s * 10.0, task_score=1.0, steps=5, wall_s=0.1, replan_time_s=0.01)
        for s in (3, 1, 2)
    ]
    (tmp_path / "episodes.jsonl").write_text("".join(json.dumps(r.to_dict()) + "\n" for r in records))
    assert [r.seed for r in finished_episodes(tmp_path)] == [1, 2, 3]
    assert [r.score for r in finished_episodes(tmp_path, seeds=range(2, 4))] == [20.0, 30.0]


def test_a_folder_in_use_by_another_evaluation_is_refused_and_left_as_it_is(tmp_path):
    out = tmp_path / "run"
    evaluate(small(episodes=1), PLANNER, out_dir=out, progress=False)
    assert not (out / ".lock").exists()  # released at the end
    log = (out / "episodes.jsonl").read_text()
    other = subprocess.Popen(["sleep", "30"])  # a live process holding the folder
    try:
        (out / ".lock").write_text(str(other.pid))
        with pytest.raises(ValueError, match=rf"in use by another evaluation process \(pid {other.pid}\)"):
            evaluate(small(episodes=2), PLANNER, out_dir=out, progress=False)
    finally:
        other.kill()
        other.wait()
    assert (out / "episodes.jsonl").read_text() == log  # nothing run or written
    assert evaluate(small(episodes=2), PLANNER, out_dir=out, progress=False)["episodes"] == 2  # a stale lock


def test_each_episode_keeps_a_trajectory_that_replays_in_the_simulator(tmp_path):
    """The stored observations, actions and rewards are the episode: a fresh environment from the same seed,
    stepped with the stored actions, gives the stored observations and both rewards, and they sum to the
    episode's recorded scores."""
    import gymnasium as gym

    from mbrl_gym.envs.task_spec import env_id
    from mbrl_gym.evaluation import episode_trajectories, finished_episodes

    out = tmp_path / "run"
    evaluate(small(), PLANNER, out_dir=out, progress=False)
    trajectories = episode_trajectories(out)
    records = {r.seed: r for r in finished_episodes(out)}
    assert sorted(trajectories) == [0, 1]
    env = gym.make(env_id("cartpole", "swingup"), control_timestep=0.01, time_limit_s=0.2)
    for seed, episode in trajectories.items():
        assert episode.seed == seed and len(episode) == records[seed].steps == 20
        assert episode.truncations[-1] and not episode.truncations[:-1].any()
        np.testing.assert_allclose(episode.rewards.sum() * 1000 / 20, records[seed].score, rtol=1e-9)
        np.testing.assert_allclose(episode.infos["task_reward"].sum() * 1000 / 20, records[seed].task_score, rtol=1e-9)
        obs, _ = env.reset(seed=seed)
        np.testing.assert_allclose(episode.observations[0], obs, atol=1e-6)
        for t, action in enumerate(episode.actions):
            obs, reward, _, _, info = env.step(action)
            np.testing.assert_allclose(episode.observations[t + 1], obs, atol=1e-5)
            assert episode.rewards[t] == pytest.approx(reward, abs=1e-9)
            assert episode.infos["task_reward"][t] == pytest.approx(info["task_reward"], abs=1e-9)
    env.close()
    # The episode log stays what it was: no trajectory in its lines.
    assert all("trajectory" not in json.loads(x) for x in (out / "episodes.jsonl").read_text().splitlines())


def test_an_unreadable_trajectory_names_its_file(tmp_path):
    from mbrl_gym.evaluation import episode_trajectories

    out = tmp_path / "run"
    evaluate(small(episodes=1), PLANNER, out_dir=out, progress=False)
    (out / "trajectories" / "seed_000000.npz").write_bytes(b"not an npz")
    with pytest.raises(ValueError, match=r"seed_000000\.npz is not a readable episode file"):
        episode_trajectories(out)
    # A folder from before trajectories were kept (or with one removed) lists the episodes that have one.
    (out / "trajectories" / "seed_000000.npz").unlink()
    assert episode_trajectories(out) == {}


def test_evaluation_folders_read_as_one_dataset_of_their_episodes(tmp_path):
    from mbrl_gym.evaluation import evaluation_episodes, finished_episodes

    evaluate(small(), PLANNER, out_dir=tmp_path / "a", progress=False)
    evaluate(small(seed=5, episodes=1), PLANNER, out_dir=tmp_path / "b", progress=False)
    data = evaluation_episodes(tmp_path / "a", tmp_path / "b")
    assert (data.info.task, data.info.control_dt, data.info.obs_dim, data.info.action_dim) == (
        "cartpole-swingup",
        0.01,
        5,
        1,
    )
    assert [e.seed for e in data] == [0, 1, 5] and data.episode_ids == [0, 1, 2]
    assert all(e.snapshot is None for e in data)
    for episode, folder, seed in zip(data, ["a", "a", "b"], [0, 1, 5], strict=True):
        kept = episode_trajectories(tmp_path / folder)[seed]
        np.testing.assert_array_equal(episode.observations, kept.observations)
        np.testing.assert_array_equal(episode.actions, kept.actions)
    scores = {r.seed: r.score for r in finished_episodes(tmp_path / "a")}
    assert data[1].rewards.sum() * 1000 / 20 == pytest.approx(scores[1], rel=1e-9)
    train, test = data.split()  # no stored split: a seeded 80/20 one, both sides non-empty
    assert len(train) + len(test) == 3 and len(train) and len(test)


def test_evaluation_episodes_refuses_what_is_no_set_of_evaluations_of_one_task(tmp_path):
    from mbrl_gym.evaluation import evaluation_episodes

    with pytest.raises(ValueError, match="at least one evaluation folder"):
        evaluation_episodes()
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileNotFoundError, match=r"empty is not an evaluation folder"):
        evaluation_episodes(tmp_path / "empty")
    evaluate(small(episodes=1), PLANNER, out_dir=tmp_path / "fine", progress=False)
    coarse = PLANNER.replace(replan_interval_s=0.05)
    evaluate(small(episodes=1, control_dt=0.05), coarse, out_dir=tmp_path / "coarse", progress=False)
    with pytest.raises(ValueError, match=r"coarse is of cartpole-swingup at a control step of 0.05 s, .*fine of "):
        evaluation_episodes(tmp_path / "fine", tmp_path / "coarse")
    (tmp_path / "fine" / "trajectories" / "seed_000000.npz").unlink()
    with pytest.raises(ValueError, match="no finished episode with a kept trajectory"):
        evaluation_episodes(tmp_path / "fine")
