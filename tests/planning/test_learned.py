import numpy as np
import pytest
import torch

from mbrl_gym.envs import get_task_spec
from mbrl_gym.models import DynamicsEnsemble, ModelConfig, save_model
from mbrl_gym.planning import CEMPlanner, LearnedDynamics, MPCPolicy, PlanGrid, planner_preset


def cartpole_model(members=3, kind="deterministic"):
    model = DynamicsEnsemble(ModelConfig(kind=kind, hidden_sizes=(16,), n_members=members, dt=0.01), 5, 1)
    obs = torch.randn(200, 5)
    model.fit_statistics(obs, torch.rand(200, 1) * 2 - 1, obs + 0.01 * torch.randn(200, 5))
    return model


def test_rollout_evaluates_every_sequence_under_every_member():
    spec = get_task_spec("cartpole-swingup")
    model = cartpole_model()
    dynamics = LearnedDynamics(model, spec.reward, spec.action_low, spec.action_high)
    start = dynamics.start_state(np.array([0.0, -1.0, 0.0, 0.0, 0.0], np.float32))
    actions = torch.rand(7, 4, 1) * 2 - 1
    rollout = dynamics.rollout(start, actions)
    assert rollout.observations.shape == (3, 7, 4, 5) and rollout.rewards.shape == (3, 7, 4)
    expected = model.rollout(start.expand(7, 5), actions)
    torch.testing.assert_close(rollout.observations, expected)
    torch.testing.assert_close(rollout.rewards, spec.reward(expected, actions.expand(3, -1, -1, -1)))
    assert bool(rollout.valid.all())


def test_non_finite_predictions_mark_the_sequence_invalid():
    spec = get_task_spec("cartpole-swingup")
    model = cartpole_model()
    with torch.no_grad():
        model.head.bias[1, 0, 0] = float("inf")  # member 1 blows up
    dynamics = LearnedDynamics(model, spec.reward, spec.action_low, spec.action_high)
    rollout = dynamics.rollout(dynamics.start_state(np.zeros(5, np.float32)), torch.zeros(2, 3, 1))
    assert not bool(rollout.valid.any()) and bool(torch.isfinite(rollout.rewards).all())


def test_stochastic_models_sample_per_step_and_are_seeded():
    spec = get_task_spec("cartpole-swingup")
    model = cartpole_model(kind="stochastic")
    runs = []
    for _ in range(2):
        dynamics = LearnedDynamics(model, spec.reward, spec.action_low, spec.action_high, seed=4)
        runs.append(dynamics.rollout(dynamics.start_state(np.zeros(5, np.float32)), torch.zeros(2, 3, 1)).observations)
    torch.testing.assert_close(runs[0], runs[1])
    mean_only = LearnedDynamics(model, spec.reward, spec.action_low, spec.action_high, sample=False)
    mean = mean_only.rollout(mean_only.start_state(np.zeros(5, np.float32)), torch.zeros(2, 3, 1)).observations
    assert not torch.allclose(runs[0], mean)


def test_from_checkpoint_checks_sizes_and_plans(tmp_path):
    model = cartpole_model()
    save_model(model, tmp_path / "model.pt", {"task": "cartpole-swingup", "action_substeps": 2})
    dynamics = LearnedDynamics.from_checkpoint(tmp_path)
    assert dynamics.action_substeps == 2 and dynamics.n_members == 3
    with pytest.raises(ValueError, match="walker-walk has observation size 24 and action size 6"):
        LearnedDynamics.from_checkpoint(tmp_path, task="walker-walk")
    config = planner_preset("cartpole-swingup", n_particles=16, horizon_s=0.2, point_dt=0.05)
    policy = MPCPolicy(dynamics, config, control_dt=0.01)
    action, _ = policy.predict(np.array([[0.0, -1.0, 0.0, 0.0, 0.0]] * 2, np.float32))
    assert action.shape == (2, 1) and np.all(np.abs(action) <= 1)
    with pytest.raises(ValueError, match=r"shape \(5,\)"):
        dynamics.start_state(np.zeros(4, np.float32))


def test_from_checkpoint_projects_the_tasks_unit_pairs_on_a_model_trained_without(tmp_path):
    model = cartpole_model()
    save_model(model, tmp_path / "model.pt", {"task": "cartpole-swingup"})
    plain = LearnedDynamics.from_checkpoint(tmp_path)
    paired = LearnedDynamics.from_checkpoint(tmp_path, project_unit_pairs=True)
    assert plain.model.config.unit_pairs == () and paired.model.config.unit_pairs == ((1, 2),)
    start = plain.start_state(np.array([0.0, -1.0, 0.0, 0.0, 0.0], np.float32))
    actions = torch.rand(6, 30, 1) * 2 - 1
    free, projected = plain.rollout(start, actions).observations, paired.rollout(start, actions).observations
    assert (torch.hypot(free[..., 1], free[..., 2]) - 1).abs().max() > 1e-3  # the untrained pair drifts
    torch.testing.assert_close(torch.hypot(projected[..., 1], projected[..., 2]), torch.ones(projected.shape[:-1]))
    same = model.with_config(unit_pairs=((1, 2),))  # the same weights: the first step is the free one, scaled
    first = free[:, :, 0].clone()
    first[..., 1:3] /= torch.hypot(first[..., 1], first[..., 2])[..., None]
    torch.testing.assert_close(projected[:, :, 0], first)
    torch.testing.assert_close(same.head.weight, model.head.weight)
    reacher = DynamicsEnsemble(ModelConfig(hidden_sizes=(16,), n_members=2, dt=0.02), 6, 2)
    save_model(reacher, tmp_path / "reacher" / "model.pt", {"task": "reacher-hard"})
    with pytest.raises(ValueError, match="reacher-hard observes no angle as a \\(cosine, sine\\) pair"):
        LearnedDynamics.from_checkpoint(tmp_path / "reacher", project_unit_pairs=True)


def test_plan_grid_averages_the_plan_over_action_substeps():
    grid = PlanGrid(horizon_s=0.08, point_dt=0.04, dynamics_dt=0.04, action_substeps=4)
    points = torch.tensor([[0.0], [4.0]])
    # Step 0 covers 0..0.04 s: the plan at 0, 0.01, 0.02, 0.03 s is 0, 1, 2, 3 -> mean 1.5.
    torch.testing.assert_close(grid.actions(points)[:, 0], torch.tensor([1.5, 4.0]))
    planner = CEMPlanner(
        LearnedDynamics(
            cartpole_model(),
            get_task_spec("cartpole-swingup").reward,
            np.array([-1.0], np.float32),
            np.array([1.0], np.float32),
            action_substeps=4,
        ),
        planner_preset("cartpole-swingup", n_particles=8),
    )
    assert planner.grid.action_substeps == 4


def test_bf16_precision_rolls_out_float32_predictions_near_fp32():
    spec = get_task_spec("cartpole-swingup")
    torch.manual_seed(0)
    model = cartpole_model()
    fp32, bf16 = (
        LearnedDynamics(model, spec.reward, spec.action_low, spec.action_high, precision=p) for p in ("fp32", "bf16")
    )
    start = fp32.start_state(np.array([0.0, -1.0, 0.0, 0.0, 0.0], np.float32))
    actions = torch.rand(16, 10, 1) * 2 - 1
    a, b = fp32.rollout(start, actions), bf16.rollout(start, actions)
    assert b.observations.dtype == torch.float32 and b.rewards.dtype == torch.float32
    torch.testing.assert_close(b.observations, a.observations, rtol=0.02, atol=0.02)
    torch.testing.assert_close(b.rewards, a.rewards, rtol=0.05, atol=0.02)
    with pytest.raises(ValueError, match="precision must be one of"):
        LearnedDynamics(model, spec.reward, spec.action_low, spec.action_high, precision="fp16")


def test_the_planner_precision_must_match_the_dynamics():
    spec = get_task_spec("cartpole-swingup")
    dynamics = LearnedDynamics(cartpole_model(), spec.reward, spec.action_low, spec.action_high, precision="bf16")
    with pytest.raises(ValueError, match="PlannerConfig.precision is 'fp32' but LearnedDynamics rolls out in 'bf16'"):
        CEMPlanner(dynamics, planner_preset("cartpole-swingup"))
    result = CEMPlanner(dynamics, planner_preset("cartpole-swingup", n_particles=8, precision="bf16")).plan(
        dynamics.start_state(np.zeros(5, np.float32))
    )
    assert result.n_valid == 8 and np.isfinite(result.predicted_return)


def test_learned_model_policy_loads_a_model_in_the_planners_precision(tmp_path):
    from mbrl_gym.planning import learned_model_policy

    save_model(cartpole_model(), tmp_path / "model.pt", {"task": "cartpole-swingup"})
    policy = learned_model_policy(tmp_path, planner_preset("cartpole-swingup", n_particles=8, precision="bf16"))
    assert policy.dynamics[0].precision == "bf16"
