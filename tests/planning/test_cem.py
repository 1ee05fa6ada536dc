import pytest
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


def test_discount_validated_and_recorded_only_where_it_is_set():
    assert "discount" not in PlannerConfig().to_dict()
    discounted = PlannerConfig(discount=0.99)
    assert discounted.to_dict()["discount"] == 0.99
    assert PlannerConfig.from_dict(discounted.to_dict()) == discounted
    for bad in (0.0, -0.5, 1.01):
        with pytest.raises(ValueError, match=r"PlannerConfig.discount must be in \(0, 1\]"):
            PlannerConfig(discount=bad)


def full_speed_return(gamma, value_slope=0.0, dt=0.05, steps=20):
    """u = 1 throughout from x = 0: x_{t+1} = dt * (t + 1), reward x_{t+1} (below 1 until the end), and a
    terminal value ``value_slope * x_T``: the discounted return in closed form."""
    rewards = sum(gamma**t * dt * (t + 1) for t in range(steps))
    return rewards + gamma**steps * value_slope * dt * steps


@pytest.mark.parametrize("gamma", [1.0, 0.9, 0.5])
def test_discounted_return_of_a_plan_matches_the_closed_form(gamma):
    # noise_std = 0: every particle is the warm start (full speed), so the score is that plan's return.
    kw = dict(n_iterations=1, n_particles=4, noise_std=0.0)
    planner = CEMPlanner(PointDynamics(), config(discount=gamma, **kw), seed=0)
    result = planner.plan(torch.zeros(1), mean=torch.ones(planner.grid.n_points, 1))
    assert result.predicted_return == pytest.approx(full_speed_return(gamma), rel=1e-5)
    # The per-step predictions stay undiscounted (they are compared with observed rewards).
    torch.testing.assert_close(result.predicted_rewards, 0.05 * torch.arange(1, 21, dtype=torch.float32))
    valued = CEMPlanner(PointDynamics(), config(discount=gamma, **kw), terminal_value=lambda o: 3.0 * o[..., 0])
    result = valued.plan(torch.zeros(1), mean=torch.ones(valued.grid.n_points, 1))
    assert result.predicted_return == pytest.approx(full_speed_return(gamma, value_slope=3.0), rel=1e-5)


def test_undiscounted_planning_is_unchanged_by_the_discount_field():
    # gamma = 1 takes the plain sum: the same plan and the same float as a config without the field set.
    plain = CEMPlanner(PointDynamics(), config(), seed=0).plan(torch.zeros(1))
    explicit = CEMPlanner(PointDynamics(), config(discount=1.0), seed=0).plan(torch.zeros(1))
    torch.testing.assert_close(plain.points, explicit.points, rtol=0, atol=0)
    assert plain.predicted_return == explicit.predicted_return == float(plain.predicted_rewards.sum())


def test_discount_shrinks_the_terminal_value_by_gamma_to_the_T():
    # A value paying 100 per unit left wins over the rewards undiscounted (the plan runs left), but at
    # gamma = 0.5 it is worth 0.5^20 ~ 1e-6 of itself after 20 steps, so the rewards win: full speed right.
    def left_value(obs):
        return -100.0 * obs[..., 0]

    undiscounted = CEMPlanner(PointDynamics(), config(), terminal_value=left_value, seed=0)
    assert float(undiscounted.grid.actions(undiscounted.plan(torch.zeros(1)).points).sum()) < 0
    # The first steps: at gamma = 0.5 the late ones weigh little either way, so CEM leaves them noisy.
    discounted = CEMPlanner(PointDynamics(), config(discount=0.5), terminal_value=left_value, seed=0)
    assert float(discounted.grid.actions(discounted.plan(torch.zeros(1)).points)[:5].mean()) > 0.8


class _StatedValue:
    """A terminal value that says its discount and time step, as ``ValueEnsemble`` does."""

    def __init__(self, discount, dt):
        self.discount, self.dt = discount, dt

    def __call__(self, obs):
        return obs[..., 0]


def test_a_terminal_value_that_states_its_discount_and_step_must_match_the_planner():
    CEMPlanner(PointDynamics(dt=0.05), config(discount=0.9), terminal_value=_StatedValue(0.9, 0.05))
    with pytest.raises(ValueError, match=r"discount 0.95 per step but PlannerConfig.discount is 0.9"):
        CEMPlanner(PointDynamics(dt=0.05), config(discount=0.9), terminal_value=_StatedValue(0.95, 0.05))
    with pytest.raises(ValueError, match=r"0.1 s apart but the planner's dynamics step is 0.05 s"):
        CEMPlanner(PointDynamics(dt=0.05), config(discount=0.9), terminal_value=_StatedValue(0.9, 0.1))


def test_a_terminal_value_of_the_wrong_shape_is_refused():
    planner = CEMPlanner(PointDynamics(n_members=2), config(n_iterations=1), terminal_value=lambda o: o[0, :, 0])
    with pytest.raises(ValueError, match=r"one value per member and sequence, \(2, 200\)"):
        planner.plan(torch.zeros(1))


def test_reward_options_are_recorded_only_where_set_and_must_match_the_dynamics_reward():
    assert "reward_options" not in PlannerConfig().to_dict()
    margin = PlannerConfig(reward_options={"spin_velocity": 20})
    assert margin.reward_options == {"spin_velocity": 20.0}
    assert PlannerConfig.from_dict(margin.to_dict()) == margin
    with pytest.raises(ValueError, match="reward_options is .*spin_velocity.* reward built with \\{\\}"):
        CEMPlanner(PointDynamics(), config(reward_options={"spin_velocity": 20.0}))
