"""The learned terminal value: TD(lambda) targets against their definition, fixed points in closed form,
save/load, warm starts, seeding, and its effect on plans of the toy point dynamics."""

import numpy as np
import pytest
import torch

from mbrl_gym.agents.value import (
    ValueConfig,
    ValueEnsemble,
    check_value_matches,
    fit_value,
    lambda_returns,
    load_value,
    planner_config_for,
    save_value,
)
from mbrl_gym.envs.layout import ObservationLayout
from mbrl_gym.envs.rewards import TaskReward
from mbrl_gym.models.data import Trajectories
from mbrl_gym.planning import CEMPlanner, MPCPolicy, PlannerConfig
from tests.planning.toy import PointDynamics, ReachReward

SMALL = dict(hidden_sizes=(32, 32), n_members=3, batch_size=64, learning_rate=3e-3)


def n_step_lambda_return(rewards, next_values, gamma, lam, t):
    """The definition: (1 - lambda) sum_n lambda^(n-1) G_t^(n) over the n-step returns that end inside
    the episode, the remaining weight lambda^(T-t-1) on the return that runs to its end."""
    horizon = len(rewards) - t

    def n_step(n):
        return sum(gamma**k * rewards[t + k] for k in range(n)) + gamma**n * next_values[t + n - 1]

    return (1 - lam) * sum(lam ** (n - 1) * n_step(n) for n in range(1, horizon)) + lam ** (horizon - 1) * n_step(
        horizon
    )


@pytest.mark.parametrize("lam", [0.0, 0.6, 1.0])
def test_lambda_returns_match_the_weighted_n_step_definition(lam):
    rng = np.random.default_rng(0)
    lengths, t_max, gamma = [7, 4], 7, 0.8
    rewards = np.zeros((2, t_max))
    next_values = np.zeros((2, t_max))
    continues = np.zeros((2, t_max))
    for i, n in enumerate(lengths):
        rewards[i, :n] = rng.uniform(-1, 1, n)
        next_values[i, :n] = rng.uniform(0, 5, n)
        continues[i, : n - 1] = 1
    next_values[1, lengths[1] - 1] = 0.0  # episode 1 terminates: its last observation is worth nothing
    got = lambda_returns(
        torch.tensor(rewards), torch.tensor(next_values)[None], torch.tensor(continues), gamma, lam
    ).numpy()[0]
    for i, n in enumerate(lengths):
        expected = [n_step_lambda_return(rewards[i, :n], next_values[i, :n], gamma, lam, t) for t in range(n)]
        np.testing.assert_allclose(got[i, :n], expected, rtol=1e-10)
        assert (got[i, n:] == 0).all()


def ring(k, period=12):
    angle = 2 * np.pi * np.asarray(k) / period
    return np.stack([np.cos(angle), np.sin(angle)], -1).astype(np.float32)


def ring_episodes(length=10, period=12):
    """Episodes that walk a ring of ``period`` states, one starting at each: every state, the truncated
    ends included, is also the start of transitions, so the fixed point is defined everywhere."""
    obs = [ring(np.arange(s, s + length + 1), period) for s in range(period)]
    return Trajectories(obs, [np.zeros((length, 1), np.float32)] * period, 0.05)


def test_constant_reward_reaches_r_over_one_minus_gamma_because_truncated_episodes_bootstrap():
    data, r, gamma = ring_episodes(), 0.5, 0.9
    fit = fit_value(
        data, [np.full(10, r)] * 12, config=ValueConfig(discount=gamma, n_updates=600, target_period=30, **SMALL)
    )
    values = fit.value(torch.as_tensor(ring(np.arange(12)))).mean(0)
    # Zeroing the ends instead would give r (1 - gamma^(10 - t)) / (1 - gamma), 3.3 on average.
    torch.testing.assert_close(values, torch.full((12,), r / (1 - gamma)), atol=0.1, rtol=0)
    assert fit.metrics["td_error_rms"] < 0.05
    assert fit.metrics["value_min"] == pytest.approx(r / (1 - gamma), abs=0.1)


def test_terminated_episodes_end_with_zero_value():
    # A chain x = 0..10 that terminates: V(x_t) = r (1 - gamma^(10 - t)) / (1 - gamma).
    length, gamma = 10, 0.9
    obs = [np.arange(length + 1, dtype=np.float32)[:, None]] * 4
    data = Trajectories(obs, [np.zeros((length, 1), np.float32)] * 4, 0.05)
    config = ValueConfig(discount=gamma, td_lambda=0.95, n_updates=600, target_period=30, **SMALL)
    fit = fit_value(data, [np.ones(length)] * 4, config=config, terminated=[True] * 4)
    values = fit.value(torch.arange(length, dtype=torch.float32)[:, None]).mean(0)
    expected = torch.tensor([(1 - gamma ** (length - t)) / (1 - gamma) for t in range(length)], dtype=torch.float32)
    torch.testing.assert_close(values, expected, atol=0.15, rtol=0)


def test_lambda_reaches_the_fixed_point_in_fewer_refreshes_than_td0():
    data, gamma = ring_episodes(), 0.9
    errors = {}
    for lam in (0.0, 0.95):
        config = ValueConfig(discount=gamma, td_lambda=lam, n_updates=300, target_period=30, **SMALL)
        values = fit_value(data, [np.full(10, 0.5)] * 12, config=config).value(torch.as_tensor(ring(np.arange(12))))
        errors[lam] = float((values.mean(0) - 5.0).abs().mean().detach())
    assert errors[0.95] < 0.5 * errors[0.0]


def test_task_reward_gives_the_same_value_as_its_rewards_passed_in():
    rng = np.random.default_rng(1)
    obs = [np.cumsum(rng.uniform(-0.05, 0.05, (21, 1)), 0).astype(np.float32) for _ in range(5)]
    act = [rng.uniform(-1, 1, (20, 1)).astype(np.float32) for _ in range(5)]
    data = Trajectories(obs, act, 0.05)
    reward = ReachReward(ObservationLayout({"x": 1}), 1)
    config = ValueConfig(n_updates=20, target_period=10, **SMALL)
    from_fn = fit_value(data, reward=reward, config=config)
    explicit = fit_value(data, [np.clip(o[1:, 0], 0, 1) for o in obs], config=config)
    for name, tensor in from_fn.value.state_dict().items():
        torch.testing.assert_close(tensor, explicit.value.state_dict()[name], rtol=0, atol=0)
    with pytest.raises(ValueError, match="not both or neither"):
        fit_value(data, config=config)
    with pytest.raises(ValueError, match="episode 0 has 20 transitions but 19 rewards"):
        fit_value(data, [np.zeros(19)] * 5, config=config)


def test_seeded_fits_are_reproducible_and_seeds_differ():
    data = ring_episodes()
    rewards = [np.full(10, 0.5)] * 12
    config = ValueConfig(n_updates=30, target_period=10, **SMALL)
    first, again = fit_value(data, rewards, config=config), fit_value(data, rewards, config=config)
    other = fit_value(data, rewards, config=config.replace(seed=1))
    obs = torch.as_tensor(ring(np.arange(12)))
    torch.testing.assert_close(first.value(obs), again.value(obs), rtol=0, atol=0)
    assert first.history == again.history
    assert not torch.equal(first.value(obs), other.value(obs))


def test_warm_start_keeps_the_function_and_continues_from_it():
    data = ring_episodes()
    rewards = [np.full(10, 0.5)] * 12
    config = ValueConfig(discount=0.9, n_updates=300, target_period=30, **SMALL)
    previous = fit_value(data, rewards, config=config).value
    # Re-standardising on shifted, rescaled data leaves the function of x unchanged.
    obs = torch.as_tensor(ring(np.arange(12)))
    before = previous(obs)
    moved = ValueEnsemble(config, 2, 0.05)
    moved.load_state_dict(previous.state_dict())
    moved.refit_inputs(3.0 * obs + 1.0)
    assert not torch.allclose(moved.obs_norm.mean, previous.obs_norm.mean)
    torch.testing.assert_close(moved(obs), before, atol=1e-5, rtol=1e-5)
    # A warm start begins where the previous fit ended; a cold one far from it.
    short = config.replace(n_updates=30)
    warm = fit_value(data, rewards, config=short, warm_start=previous)
    cold = fit_value(data, rewards, config=short)
    assert warm.history[0]["td_error_rms"] < 0.2 * cold.history[0]["td_error_rms"]
    assert abs(warm.metrics["value_mean"] - 5.0) < abs(cold.metrics["value_mean"] - 5.0)
    with pytest.raises(ValueError, match="warm-start from a value of the same configuration"):
        fit_value(data, rewards, config=short.replace(discount=0.95), warm_start=previous)
    with pytest.raises(ValueError, match="0.05 s apart, the trajectories are 0.1 s apart"):
        slow = Trajectories(data.observations, data.actions, 0.1)
        fit_value(slow, rewards, config=short, warm_start=previous)


def test_save_load_round_trip_and_bad_files(tmp_path):
    fit = fit_value(
        ring_episodes(), [np.full(10, 0.5)] * 12, config=ValueConfig(n_updates=20, target_period=10, **SMALL)
    )
    value = fit.value
    value.pessimism = 0.5
    save_value(value, tmp_path / "value.pt", meta={"task": "ring"})
    loaded = load_value(tmp_path / "value.pt")
    obs = torch.as_tensor(ring(np.arange(12)))
    torch.testing.assert_close(loaded(obs), value(obs), rtol=0, atol=0)
    assert (loaded.discount, loaded.dt, loaded.pessimism) == (value.discount, 0.05, 0.5)
    assert loaded.meta["task"] == "ring" and loaded.meta["fit"] == fit.metrics
    assert (tmp_path / "value.json").exists()

    corrupt = tmp_path / "corrupt.pt"
    corrupt.write_bytes((tmp_path / "value.pt").read_bytes()[:200])
    with pytest.raises(ValueError) as error:
        load_value(corrupt)
    message = str(error.value)
    assert "\n" not in message and str(corrupt) in message and "fit the value again" in message
    foreign = tmp_path / "foreign.pt"
    torch.save({"format": "something else"}, foreign)
    with pytest.raises(ValueError, match="is not an mbrl_gym value ensemble"):
        load_value(foreign)
    with pytest.raises(FileNotFoundError):
        load_value(tmp_path / "missing.pt")


def test_terminal_value_is_the_members_mean_less_k_times_their_spread():
    value = ValueEnsemble(ValueConfig(**SMALL), obs_dim=2, dt=0.05)
    obs = torch.randn(4, 7, 2, generator=torch.Generator().manual_seed(0))  # [E dynamics members, N, O]
    members = value(obs)
    assert members.shape == (3, 4, 7)
    torch.testing.assert_close(value.terminal_value(obs), members.mean(0).detach())
    value.pessimism = 2.0
    expected = members.mean(0) - 2.0 * members.std(0, correction=0)
    torch.testing.assert_close(value.terminal_value(obs), expected.detach())


def test_value_and_planner_must_share_discount_and_step():
    value = ValueEnsemble(ValueConfig(discount=0.98, **SMALL), obs_dim=1, dt=0.05)
    with pytest.raises(ValueError, match=r"discount 0.98 per step but PlannerConfig.discount is 1.0"):
        check_value_matches(PlannerConfig(), 0.05, value)
    with pytest.raises(ValueError, match=r"0.05 s apart but the planner's dynamics step is 0.01 s"):
        check_value_matches(PlannerConfig(discount=0.98), 0.01, value)
    config = planner_config_for(value, PlannerConfig(horizon_s=0.5, point_dt=0.1), 0.05)
    assert config.discount == 0.98
    check_value_matches(config, 0.05, value)
    # The planner checks a ValueEnsemble's hook on its own, and so does every MPCPolicy planner.
    with pytest.raises(ValueError, match="PlannerConfig.discount is 1.0"):
        CEMPlanner(PointDynamics(), PlannerConfig(horizon_s=0.5, point_dt=0.1), terminal_value=value.terminal_value)
    with pytest.raises(ValueError, match="PlannerConfig.discount is 1.0"):
        MPCPolicy(
            PointDynamics(), PlannerConfig(horizon_s=0.5, point_dt=0.1), 0.05, terminal_value=value.terminal_value
        )
    policy = MPCPolicy(PointDynamics(), config, 0.05, terminal_value=value.terminal_value)
    action, _ = policy.predict(np.zeros(1, np.float32))
    assert action.shape == (1,)


class BeyondReward(TaskReward):
    description = "1 beyond |x| = 2 on one side, else 0: out of a 0.5 s plan's reach from 0"

    def __init__(self, side):
        super().__init__(ObservationLayout({"x": 1}), 1)
        self.side = side

    def compute(self, next_obs, action):
        return (self.side * next_obs[..., 0] > 2.0) * 1.0


def behaviour_episodes(side, n=40, steps=40, dt=0.05, seed=0):
    """A point driven towards ``side`` at a random constant speed from random starts, rewarded beyond
    x = 2 * side: its value grows the nearer the point starts to that end."""
    rng = np.random.default_rng(seed)
    obs, act = [], []
    for _ in range(n):
        u = side * rng.uniform(0.5, 1)
        x = rng.uniform(-3, 3) + dt * u * np.arange(steps + 1)
        obs.append(x[:, None].astype(np.float32))
        act.append(np.full((steps, 1), u, np.float32))
    data = Trajectories(obs, act, dt)
    return data, BeyondReward(side)


@pytest.mark.parametrize("side", [1.0, -1.0])
def test_a_fitted_value_steers_a_short_plan_towards_reward_beyond_its_horizon(side):
    data, reward = behaviour_episodes(side)
    value = fit_value(
        data, reward=reward, config=ValueConfig(discount=0.95, n_updates=300, target_period=30, **SMALL)
    ).value
    dynamics = PointDynamics()
    dynamics.reward = reward
    # 10 steps of 0.05 s reach x = 0.5 at most: every plan from 0 earns 0, so only V tells them apart.
    base = PlannerConfig(horizon_s=0.5, point_dt=0.1, n_particles=100, n_iterations=4, noise_beta=0.0)
    for seed in range(2):
        planner = CEMPlanner(dynamics, planner_config_for(value, base, dynamics.dt), value.terminal_value, seed=seed)
        result = planner.plan(torch.zeros(1))
        assert result.predicted_return > 0  # all of it from the value
        end = dynamics.dt * float(planner.grid.actions(result.points).sum())
        assert side * end > 0.3  # most of the way to the reach of full speed, 0.5, on the rewarded side
