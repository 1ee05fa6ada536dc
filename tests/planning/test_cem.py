import torch

from mbrl_gym.planning import CEMPlanner, PlannerConfig

from .toy import PointDynamics, SplitOpinionDynamics, optimal_return


def config(**kw):
    base = dict(horizon_s=1.0, point_dt=0.1, n_particles=200, n_iterations=3, noise_std=0.5, noise_beta=0.0)
    return PlannerConfig(**{**base, **kw})


def mean_ratio(**kw):
    """Planned return over the closed-form optimum, averaged over three seeds."""
    ratios = [
        CEMPlanner(PointDynamics(), config(**kw), seed=s).plan(torch.zeros(1)).predicted_return / optimal_return()
        for s in range(3)
    ]
    return sum(ratios) / len(ratios)


def test_cem_approaches_the_closed_form_optimum():
    planner = CEMPlanner(PointDynamics(), config(n_iterations=6, noise_beta=2.0), seed=0)
    result = planner.plan(torch.zeros(1))
    assert result.predicted_return >= 0.95 * optimal_return()
    assert float(result.points[0, 0]) > 0.9  # the optimal first action is full speed
    assert result.points.shape == (planner.grid.n_points, 1)
    assert bool((result.points.abs() <= 1).all())
    assert result.n_valid == result.n_evaluated == 1200
    # The returned prediction is the plan's own closed-form return.
    x = planner.grid.actions(result.points)[:, 0].cumsum(0) * 0.05
    assert abs(float(x.clamp(0, 1).sum()) - result.predicted_return) < 1e-4


def test_more_iterations_and_colored_noise_plan_better_on_a_smooth_problem():
    assert mean_ratio(n_iterations=3) > mean_ratio(n_iterations=1) + 0.2
    assert mean_ratio(n_iterations=3, noise_beta=2.0) > mean_ratio(n_iterations=3, noise_beta=0.0)


def test_elite_mean_mode_and_seeding():
    planner = CEMPlanner(PointDynamics(), config(argmax=False, n_iterations=6, noise_beta=2.0), seed=3)
    result = planner.plan(torch.zeros(1))
    assert result.predicted_return >= 0.8 * optimal_return()
    again = CEMPlanner(PointDynamics(), config(argmax=False, n_iterations=6, noise_beta=2.0), seed=3)
    torch.testing.assert_close(result.points, again.plan(torch.zeros(1)).points)


def test_keep_mean_never_returns_worse_than_the_warm_start():
    planner = CEMPlanner(PointDynamics(), config(n_iterations=1, n_particles=4, noise_std=1.0), seed=0)
    best = torch.ones(planner.grid.n_points, 1)  # the optimum itself
    result = planner.plan(torch.zeros(1), mean=best)
    assert abs(result.predicted_return - optimal_return()) < 1e-4
    no_keep = CEMPlanner(PointDynamics(), config(n_iterations=1, n_particles=4, noise_std=1.0, keep_mean=False))
    assert no_keep.plan(torch.zeros(1), mean=best).predicted_return < optimal_return() - 1e-3


def test_terminal_value_changes_the_objective():
    # With a value that pays for being far left, the plan runs left instead of right.
    planner = CEMPlanner(PointDynamics(), config(), terminal_value=lambda obs: -100.0 * obs[..., 0], seed=0)
    result = planner.plan(torch.zeros(1))
    assert float(planner.grid.actions(result.points).sum()) < 0


def test_ensemble_rewards_are_averaged_over_members():
    planner = CEMPlanner(PointDynamics(n_members=3), config(n_iterations=1), seed=0)
    result = planner.plan(torch.zeros(1))
    assert result.predicted_rewards.shape == (planner.grid.n_steps,)


def test_precision_is_recorded_only_where_it_is_not_fp32():
    # Records and experiment hashes of configs from before the field existed stay the same.
    assert "precision" not in PlannerConfig().to_dict()
    bf16 = PlannerConfig(precision="bf16")
    assert bf16.to_dict()["precision"] == "bf16"
    assert PlannerConfig.from_dict(bf16.to_dict()) == bf16
    assert PlannerConfig.from_dict(PlannerConfig().to_dict()).precision == "fp32"


def first_moves(dynamics, **kw):
    """The mean planned action over the first half of the horizon, over three seeds."""
    moves = []
    for seed in range(3):
        planner = CEMPlanner(dynamics, config(n_iterations=4, noise_beta=2.0, **kw), seed=seed)
        actions = planner.grid.actions(planner.plan(torch.zeros(1)).points)
        moves.append(float(actions[: len(actions) // 2].mean()))
    return sum(moves) / len(moves)


def test_uncertainty_penalty_trades_the_mean_return_against_member_disagreement():
    # Right pays (1 + 3) / 2 = 2x on average with a spread of 1x; left is certain but loses.
    # lambda = 0: full speed right. lambda = 3: right scores (2 - 3) x < 0, so the plan stays put.
    assert first_moves(SplitOpinionDynamics()) > 0.9
    assert abs(first_moves(SplitOpinionDynamics(), uncertainty_penalty=3.0)) < 0.2
    # Optimism keeps (and rewards) the uncertain direction.
    assert first_moves(SplitOpinionDynamics(), uncertainty_penalty=-1.0) > 0.8


def test_uncertainty_penalty_changes_nothing_with_one_member():
    plain = CEMPlanner(PointDynamics(), config(), seed=0).plan(torch.zeros(1))
    penalised = CEMPlanner(PointDynamics(), config(uncertainty_penalty=5.0), seed=0).plan(torch.zeros(1))
    torch.testing.assert_close(plain.points, penalised.points)
    assert plain.predicted_return == penalised.predicted_return


def test_uncertainty_penalty_is_recorded_only_where_it_is_set():
    assert "uncertainty_penalty" not in PlannerConfig().to_dict()
    pessimistic = PlannerConfig(uncertainty_penalty=0.5)
    assert PlannerConfig.from_dict(pessimistic.to_dict()) == pessimistic
