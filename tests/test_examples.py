"""Smoke tests of examples/: each script's main() with tiny budgets (seconds each)."""

from __future__ import annotations

import argparse
import importlib.util
import math
import sys
from pathlib import Path

import numpy as np
import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
TINY_COLLECT = ["--timesteps", "200", "--episodes", "2", "--seconds", "0.5"]


def load_example(name: str):
    """Import examples/<name>.py as a module (the scripts are not a package)."""
    spec = importlib.util.spec_from_file_location(f"example_{name}", EXAMPLES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


@pytest.fixture(autouse=True)
def _in_tmp(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))


def test_every_example_has_a_smoke_test():
    tested = {"mpc_true_model", "collect_dataset", "train_and_plan", "model_learning_wrapper", "dyna_learned_env"}
    tested |= {"terminal_value_cartpole", "distill_cartpole", "uncertainty_penalty_cartpole", "compare_learning_runs"}
    tested |= {"distill_refit", "random_episode_coverage", "ball_in_cup_reward_map", "continue_episode"}
    tested |= {"train_on_planner_queries"}
    scripts = {p.stem for p in EXAMPLES.glob("*.py") if not p.stem.startswith("torchrl_")}
    assert scripts <= tested, f"examples without a smoke test: {sorted(scripts - tested)}"


def test_mpc_true_model():
    result = load_example("mpc_true_model").main(["--seconds", "0.2", "--particles", "8"])
    assert 0 <= result["score"] <= 1000 and math.isfinite(result["mean_return"])


def test_collect_dataset(tmp_path):
    out = tmp_path / "collect"
    result = load_example("collect_dataset").main(
        [*TINY_COLLECT, "--snapshots", "2", "--learning-starts", "100", "--out", str(out), "--no-progress"]
    )
    assert result["episodes"] == 4 and result["train"] == 2 and result["test"] == 2
    assert (out / "progress.json").is_file()


def test_train_and_plan(tmp_path):
    result = load_example("train_and_plan").main(
        [*TINY_COLLECT, "--updates", "50", "--particles", "8", "--out", str(tmp_path / "tp"), "--no-progress"]
    )
    assert Path(result["model"]).is_file()
    assert 0 <= result["learned"] <= 1000 and 0 <= result["true"] <= 1000


def test_model_learning_wrapper():
    result = load_example("model_learning_wrapper").main(
        ["--steps", "200", "--train-every", "200", "--updates", "50", "--members", "2", "--seconds", "0.5"]
    )
    assert result["transitions"] == 200 and result["model"].n_members == 2
    assert math.isfinite(result["trajectory_mse"])


def test_dyna_learned_env():
    result = load_example("dyna_learned_env").main(
        [
            "--random-episodes",
            "2",
            "--updates",
            "50",
            "--agent-steps",
            "200",
            "--seconds",
            "0.5",
            "--eval-episodes",
            "1",
        ]
    )
    assert math.isfinite(result["real_return"]) and math.isfinite(result["model_return"])


@pytest.fixture
def tiny_model(tmp_path):
    """A cartpole model and its dataset from train_and_plan at tiny budgets."""
    load_example("train_and_plan").main(
        [*TINY_COLLECT, "--updates", "50", "--particles", "8", "--out", str(tmp_path / "tp"), "--no-progress"]
    )
    return tmp_path / "tp"


def test_terminal_value_cartpole(tiny_model, tmp_path):
    args = ["--model", str(tiny_model / "model"), "--data", str(tiny_model / "data")]
    args += ["--value-updates", "20", "--target-period", "10", "--episodes", "1", "--seconds", "0.1"]
    summary = load_example("terminal_value_cartpole").main([*args, "--particles", "8", "--out", str(tmp_path / "tv")])
    assert set(summary["conditions"]) == {"long", "short_value", "short"}
    assert summary["planners"]["short_value"]["discount"] == 0.99 and "discount" not in summary["planners"]["long"]
    assert (tmp_path / "tv" / "value.pt").is_file() and (tmp_path / "tv" / "summary.json").is_file()


def test_distill_cartpole(tiny_model, tmp_path):
    args = ["--model", str(tiny_model / "model"), "--iterations", "1", "--bc-episodes", "1", "--eval-episodes", "1"]
    args += ["--seconds", "0.2", "--particles", "8", "--out", str(tmp_path / "d"), "--no-progress"]
    report = load_example("distill_cartpole").main(args)
    assert report["score_ratio"] is not None and report["predict_s_per_step"]["speedup"] > 1
    assert Path(report["student_path"]).is_file() and (tmp_path / "d" / "results.json").is_file()


def test_distill_refit(tiny_model, tmp_path):
    args = ["--model", str(tiny_model / "model"), "--iterations", "1", "--bc-episodes", "2", "--eval-episodes", "0"]
    args += ["--teacher-noise", "0.3", "--clean-bc-episodes", "1"]
    args += ["--seconds", "0.2", "--particles", "8", "--out", str(tmp_path / "d"), "--no-progress"]
    first = load_example("distill_cartpole").main(args)
    assert first["distill_summary"]["clean_bc_episodes"] == 1
    refit = load_example("distill_refit")
    report = refit.main(
        ["--labels", f"{tmp_path / 'd' / 'distill'}:0", str(tmp_path / "d" / "distill"), "--out", str(tmp_path / "r")]
        + ["--candidates", "1", "--epochs", "1", "--selection-episodes", "1", "--episodes", "1"]
    )
    # Iteration 0 (2 episodes of 20 steps) once, then iterations 0 and 1 (a 20-step DAgger episode) again.
    assert [s["states"] for s in report["labels"]] == [40, 60]
    assert len(report["heldout_scores"]) == 1 and (tmp_path / "r" / "results.json").is_file()
    with pytest.raises(SystemExit, match="no finished iteration"):
        refit.main(["--labels", f"{tmp_path / 'd' / 'distill'}:7", "--out", str(tmp_path / "r2")])


def tiny_agent(out_dir, seconds, updates, seed=0):
    """An MPCAgent on cartpole with a one-layer two-member ensemble and an 8-particle planner."""
    from mbrl_gym.agents import AgentConfig, MPCAgent
    from mbrl_gym.models import ModelConfig
    from mbrl_gym.planning import planner_preset

    config = AgentConfig(
        task="cartpole-swingup",
        time_limit_s=seconds,
        updates_per_round=updates,
        validation_block_s=seconds / 4,
        model=ModelConfig(hidden_sizes=(16,), n_members=2),
        planner=planner_preset("cartpole-swingup", n_particles=8, horizon_s=0.1),
        seed=seed,
    )
    return MPCAgent("cartpole-swingup", config, out_dir=out_dir, verbose=0)


def test_uncertainty_penalty_cartpole(tmp_path):
    tiny_agent(tmp_path / "agent", seconds=0.3, updates=10).learn(30)
    model = tmp_path / "agent" / "rounds" / "round_000" / "model"
    args = ["--model", str(model), "--penalties", "0", "2", "--episodes", "2", "--time-limit-s", "0.2"]
    result = load_example("uncertainty_penalty_cartpole").main([*args, "--n-particles", "8", "--out", "pen"])
    assert [row["uncertainty_penalty"] for row in result["rows"]] == [0.0, 2.0]
    assert all(len(row["task_scores"]) == 2 and 0 <= row["mean"] <= 1000 for row in result["rows"])


def test_compare_learning_runs(tmp_path):
    runs = []
    for seed in (0, 1):
        agent = tiny_agent(tmp_path / f"run{seed}", seconds=0.2, updates=5, seed=seed)
        agent.learn(40)
        runs.append(([e.metadata["task_score"] for e in agent.episodes], f"loop=run{seed}"))
    example = load_example("compare_learning_runs")
    result = example.main([runs[0][1], runs[1][1], "--reference", "true=500", "--out", "curves.png"])
    assert result["scores"]["loop"] == [runs[0][0], runs[1][0]]
    assert (tmp_path / "curves.png").stat().st_size > 0
    from_record = example.main(["H = 1=run0/agent_state.json", "--out", "record.png"])  # a run's small record alone
    assert from_record["scores"]["H = 1"] == [runs[0][0]]  # a label may hold "="


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["x=nowhere"], "no episodes/ folder"),
        (["nowhere"], "LABEL=FOLDER"),
        (["x=run0", "--reference", "true=high"], "NAME=SCORE with a number"),
    ],
)
def test_compare_learning_runs_bad_arguments(tmp_path, capsys, argv, message):
    (tmp_path / "run0" / "episodes").mkdir(parents=True)
    with pytest.raises(SystemExit) as exit_info:
        load_example("compare_learning_runs").main(argv)
    assert exit_info.value.code == 2 and message in capsys.readouterr().err


def test_random_episode_coverage():
    result = load_example("random_episode_coverage").main(
        ["--task", "reacher-easy", "--time-limit-s", "0.4", "--betas", "0", "2", "--episodes", "1"]
    )
    white, colored = result[(0.0, 0)], result[(2.0, 0)]
    assert white["low"].shape == (6,) and 0 <= white["beyond"] <= 1
    assert np.isfinite(white["low"]).all() and (white["low"] <= white["high"]).all()
    assert not np.array_equal(white["high"], colored["high"])  # the colours act differently from one reset


def test_ball_in_cup_reward_map(tmp_path):
    result = load_example("ball_in_cup_reward_map").main(["--out", str(tmp_path / "map.png"), "--resolution", "21"])
    assert (tmp_path / "map.png").is_file() and result["points"] == 0
    # Under the cup's bottom the straight line is short, the way over the rim long.
    assert result["rim_path=1"]["under_the_cup"] < 0.5 < 0.9 < result["straight (the paper's)"]["under_the_cup"]


def test_continue_episode(tmp_path):
    from mbrl_gym.cli import main

    out = tmp_path / "eval"
    flags = ["--time-limit-s", "0.2", "--n-particles", "8", "--no-progress", "--threads", "1", "--out", str(out)]
    assert main(["evaluate", "--task", "cartpole-swingup", "--episodes", "1", "--seed", "3", *flags]) == 0
    example = load_example("continue_episode")
    taken = ["--from", str(out), "--seed", "3", "--at-s", "0.1", "--for-s", "0.05", "--n-particles", "8"]
    result = example.main(taken)
    assert result["steps"] == 5 and 0 <= result["score"] <= 1000
    # The stretch kept: six observations from the take-over on, five actions, the rewards the score averages.
    kept = example.main([*taken, "--noise-std", "0.3", "--elite-mean", "--out", str(tmp_path / "stretch.npz")])
    stretch = np.load(tmp_path / "stretch.npz")
    assert stretch["observations"].shape == (6, 5) and stretch["actions"].shape == (5, 1)
    assert 1000 * stretch["task_rewards"].mean() == pytest.approx(kept["score"])
    # The replay reaches the evaluation's own state: its observation there is the recorded one.
    env, obs, task = example.replay_to(out, 3, 0.1)
    from mbrl_gym.evaluation.runner import episode_trajectories

    np.testing.assert_allclose(obs, episode_trajectories(out)[3].observations[10], atol=1e-6)
    env.close()
    with pytest.raises(ValueError, match="no trajectory of environment seed 4"):
        example.main([*taken[:3], "4", *taken[4:]])
    with pytest.raises(ValueError, match="outside the episode"):
        example.replay_to(out, 3, 5.0)
    assert example.reward_option("rim_path=1") == ("rim_path", 1.0)
    with pytest.raises(argparse.ArgumentTypeError, match="expected NAME=NUMBER"):
        example.reward_option("rim_path")


def test_train_on_planner_queries(tmp_path):
    from mbrl_gym.cli import main
    from mbrl_gym.envs import make_dmc_env
    from mbrl_gym.evaluation.runner import episode_trajectories

    out = tmp_path / "eval"
    flags = ["--time-limit-s", "0.2", "--n-particles", "8", "--no-progress", "--threads", "1", "--out", str(out)]
    assert main(["evaluate", "--task", "cartpole-swingup", "--episodes", "2", "--seed", "3", *flags]) == 0
    example = load_example("train_on_planner_queries")
    queries = example.planner_queries([out], [4], every=5, per_state=3)
    # Steps 0, 5, ..., 15 of the 20-step episode, three candidates each: the planner's horizon from each state.
    assert len(queries) == 12 and all(len(e) == 125 for e in queries)
    assert queries.info.task == "cartpole-swingup" and queries.info.control_dt == 0.01
    # The first candidate at a state is the centre, the actions the episode took next at the control points: the
    # simulator stepping it from the recorded state starts where the episode does.
    recorded = episode_trajectories(out)[4]
    env = make_dmc_env("cartpole-swingup", control_timestep=0.01)
    obs, _ = env.reset(seed=4)
    np.testing.assert_allclose(queries[0].observations[0], recorded.observations[0], atol=1e-6)
    np.testing.assert_allclose(queries[0].actions[0], recorded.actions[0], atol=1e-6)
    first, *_ = env.step(queries[0].actions[0])
    np.testing.assert_allclose(queries[0].observations[1], first, atol=1e-5)
    # A query away from the start, not the centre, is what an agent gets through the Gym API alone: the same
    # seeded reset, the episode's own actions to step 5, then the candidate's actions, stepped one by one.
    branch = queries[4]
    env.reset(seed=4)
    for action in recorded.actions[:5]:
        env.step(action)
    stepped = [env.step(action) for action in branch.actions]
    np.testing.assert_allclose(branch.observations[1:], np.stack([s[0] for s in stepped]), atol=1e-5)
    np.testing.assert_allclose(branch.rewards, np.array([s[1] for s in stepped]), atol=1e-5)
    assert not np.allclose(branch.actions, queries[3].actions)  # a push away from the centre, not the plan itself
    env.close()
    with pytest.raises(ValueError, match="no kept trajectory of environment seeds"):
        example.planner_queries([out], [9], every=5, per_state=3)
    with pytest.raises(ValueError, match="environment seed 3 has episodes in both"):
        example.planner_queries([out, out], [3], every=5, per_state=3)
    # The whole script: a tiny dataset, the queries of both episodes beside it, a few updates.
    load_example("collect_dataset").main([*TINY_COLLECT, "--out", str(tmp_path / "collect"), "--no-progress"])
    args = ["--dataset", str(tmp_path / "collect"), "--from", str(out), "--seeds", "3", "4", "--every", "10"]
    result = example.main([*args, "--per-state", "2", "--updates", "4", "--out", str(tmp_path / "m"), "--threads", "1"])
    assert result["queries"] == 8 and Path(result["model"]).is_file()
