"""The TorchRL planner benchmark compares like with like: its TorchRL env predicts what our rollout predicts."""

import importlib.util
import json
from pathlib import Path

import numpy as np
import torch

from mbrl_gym.envs import get_task_spec
from mbrl_gym.models import DynamicsEnsemble, ModelConfig
from mbrl_gym.planning import LearnedDynamics

_PATH = Path(__file__).resolve().parents[2] / "benchmarks" / "torchrl_planner_benchmark.py"
_SPEC = importlib.util.spec_from_file_location("torchrl_planner_benchmark", _PATH)
bench = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(bench)


def small_model(members=3):
    torch.manual_seed(0)
    model = DynamicsEnsemble(ModelConfig(hidden_sizes=(16, 16), n_members=members, dt=0.01), 5, 1)
    obs = torch.randn(300, 5)
    model.fit_statistics(obs, torch.rand(300, 1) * 2 - 1, obs + 0.01 * torch.randn(300, 5))
    return model.eval()


def test_torchrl_env_predicts_what_the_ensemble_rollout_predicts():
    spec = get_task_spec("cartpole-swingup")
    model = small_model()
    env = bench.EnsembleModelEnv(model, spec.reward, spec.action_low, spec.action_high)
    start = torch.from_numpy(bench.START_OBS)
    actions = torch.rand(6, 7, 1) * 2 - 1  # [N, T, A]

    td = bench.torchrl_rollout(env, start, actions)
    observed = td.get(("next", bench.STATE_KEY))  # [N, T, E, O]
    rewards = td.get(("next", "reward"))[..., 0]  # [N, T]
    assert observed.shape == (6, 7, 3, 5) and rewards.shape == (6, 7)
    torch.testing.assert_close(td.get("action"), actions)

    with torch.no_grad():
        expected = model.rollout(start.expand(6, 5), actions)  # [E, N, T, O]
    torch.testing.assert_close(observed.permute(2, 0, 1, 3), expected)
    members_differ = (expected[0] - expected[1]).abs().max()
    assert members_differ > 1e-4  # every candidate really goes through every member
    expected_rewards = spec.reward(expected, actions.expand(3, -1, -1, -1)).mean(0)
    torch.testing.assert_close(rewards, expected_rewards)

    # ... and what our planner scores sequences by.
    dynamics = LearnedDynamics(model, spec.reward, spec.action_low, spec.action_high)
    ours = dynamics.rollout(dynamics.start_state(bench.START_OBS), actions)
    torch.testing.assert_close(rewards, ours.rewards.mean(0))


def test_torchrl_planner_returns_an_action_within_bounds():
    spec = get_task_spec("cartpole-swingup")
    env = bench.EnsembleModelEnv(small_model(), spec.reward, spec.action_low, spec.action_high)
    planner = bench.TorchRLCEMPlanner(env, planning_horizon=4, optim_steps=2, num_candidates=10, top_k=3)
    with torch.no_grad():
        out = planner(env.initial_state(torch.from_numpy(bench.START_OBS)))
    action = out.get("action")
    assert action.shape == (1,) and bool(env.action_spec.is_in(action))
    assert np.all(np.isfinite(action.numpy()))


def test_main_runs_with_small_sizes(tmp_path, capsys):
    out = tmp_path / "result.json"
    row = bench.main(
        ["--repeats", "1", "--particles", "20", "--horizon-steps", "5", "--threads", "1", "--json", str(out)]
    )
    assert json.loads(out.read_text()) == row
    assert row["particles"] == 20 and row["horizon_steps"] == 5 and row["control_points"] == 3
    assert row["members"] == 5 and row["hidden_sizes"] == [128, 128]
    assert row["ours_ms"] > 0 and row["torchrl_ms"] > 0 and row["ratio_torchrl_over_ours"] > 0
    assert "torchrl / ours" in capsys.readouterr().out
