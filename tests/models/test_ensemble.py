import json
import math

import pytest
import torch

from mbrl_gym.models import DynamicsEnsemble, EnsembleLinear, ModelConfig, load_model, save_model
from mbrl_gym.models.ensemble import balanced_chunks, bounded_std
from mbrl_gym.models.losses import gaussian_nll, multi_step_loss

from .linear_system import oscillator


def make(kind="deterministic", members=3):
    data = oscillator(4, 50)
    model = DynamicsEnsemble(ModelConfig(kind=kind, hidden_sizes=(16, 16), n_members=members, dt=0.01), 2, 1)
    model.fit_statistics(*data.transitions())
    return model, data


def test_ensemble_linear_equals_a_loop_over_member_layers():
    layer = EnsembleLinear(4, 3, 5)
    x = torch.randn(4, 7, 3)
    expected = torch.stack([x[e] @ layer.weight[e] + layer.bias[e] for e in range(4)])
    torch.testing.assert_close(layer(x), expected)
    assert not torch.allclose(layer.weight[0], layer.weight[1])  # members start apart


@pytest.mark.parametrize(
    "threads, rows, chunks", [(2, 64, 2), (2, 63, 1), (3, 96, 3), (4, 128, 4), (4, 64, 1), (5, 64, 1)]
)
def test_balanced_chunks(threads, rows, chunks):
    previous = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        assert balanced_chunks(5, rows, torch.device("cpu")) == chunks
        assert balanced_chunks(1, rows, torch.device("cpu")) == 1
    finally:
        torch.set_num_threads(previous)


def test_integrator_step_is_obs_plus_dt_times_the_denormalised_rate():
    model, _ = make()
    with torch.no_grad():
        model.head.weight.zero_()
        model.head.bias.zero_()
    obs = torch.randn(3, 5, 2)
    next_obs = model.step(obs, torch.zeros(3, 5, 1))
    torch.testing.assert_close(next_obs, obs + 0.01 * model.target_norm.mean)


def test_rollout_shapes_and_shared_start():
    model, _ = make()
    out = model.rollout(torch.zeros(4, 2), torch.zeros(4, 6, 1))
    assert out.shape == (3, 4, 6, 2)
    step1 = model.step(torch.zeros(3, 4, 2), torch.zeros(3, 4, 1))
    torch.testing.assert_close(out[:, :, 0], step1)


def test_bounded_std_stays_in_bounds_and_is_smooth():
    raw = torch.linspace(-50, 50, 1001, requires_grad=True)
    std = bounded_std(raw, 0.01, 2.0)
    assert float(std.min()) >= 0.01 - 1e-7 and float(std.max()) <= 2.0 + math.log1p(math.exp(-1.99)) + 1e-6
    assert bool((std[1:] >= std[:-1]).all())
    std.sum().backward()
    assert torch.isfinite(raw.grad).all()


def test_multi_step_loss_matches_a_manual_unroll():
    model, data = make()
    obs, act = data.windows(3, max_windows=8)
    obs, act = obs.expand(3, -1, -1, -1), act.expand(3, -1, -1, -1)
    x1 = model.step(obs[:, :, 0], act[:, :, 0])
    x2 = model.step(x1, act[:, :, 1])
    e1 = ((obs[:, :, 1] - x1) ** 2 / model.obs_var).mean(dim=(1, 2)).sum()
    e2 = ((obs[:, :, 2] - x2) ** 2 / model.obs_var).mean(dim=(1, 2)).sum()
    torch.testing.assert_close(multi_step_loss(model, obs, act, 1), e1)
    torch.testing.assert_close(multi_step_loss(model, obs, act, 2), (e1 + e2) / 2)


def test_gaussian_nll_equals_the_normal_log_density():
    model, data = make("stochastic")
    obs, act, nxt = (t[:10].expand(3, -1, -1) for t in data.transitions())
    mean, std = model(obs, act)
    target = model.target_norm.normalize((nxt - obs) / model.dt)
    expected = -torch.distributions.Normal(mean, std).log_prob(target).mean(dim=(1, 2)).sum()
    torch.testing.assert_close(gaussian_nll(model, obs, act, nxt), expected)
    with pytest.raises(ValueError, match="stochastic"):
        gaussian_nll(make()[0], obs, act, nxt)


def test_input_noise_follows_the_data_covariance():
    model, data = make()
    obs = torch.zeros(200000, 2)
    noise = model.input_noise(obs, 0.5, torch.Generator().manual_seed(0))
    covariance = torch.cov(noise.T)
    expected = 0.25 * torch.cov(data.transitions()[0].T)
    torch.testing.assert_close(covariance, expected, rtol=0.05, atol=1e-4)
    assert model.input_noise(obs, 0.0) is obs


def test_model_config_validation():
    with pytest.raises(ValueError, match="kind"):
        ModelConfig(kind="bayesian")
    with pytest.raises(ValueError, match="activation"):
        ModelConfig(activation="tanh")
    with pytest.raises(ValueError, match="sigma_min"):
        ModelConfig(sigma_min=1.0, sigma_max=0.5)
    assert ModelConfig.from_dict(ModelConfig(hidden_sizes=[8, 8]).to_dict()).hidden_sizes == (8, 8)
    assert math.isclose(ModelConfig().dt, 0.01)


@pytest.mark.parametrize(
    "kind, hidden, activation, n_seq, per_member_actions, threads",
    [
        ("deterministic", (32, 32), "silu", 64, False, 2),  # 2 chunks per member
        ("deterministic", (16,), "relu", 7, True, 2),  # odd batch: no chunking
        ("deterministic", (8, 8, 8), "elu", 12, False, 1),
        ("stochastic", (16, 16), "relu", 10, False, 3),  # the mean of the Gaussian head
    ],
)
def test_fused_inference_rollout_equals_stepping_the_model(
    kind, hidden, activation, n_seq, per_member_actions, threads
):
    torch.manual_seed(0)
    model = DynamicsEnsemble(ModelConfig(kind=kind, hidden_sizes=hidden, activation=activation, n_members=5), 4, 2)
    obs = torch.randn(300, 4) * 3 + 1
    model.fit_statistics(obs, torch.randn(300, 2) * 0.5, obs + 0.02 * torch.randn(300, 4))
    obs0 = torch.randn(n_seq, 4)
    actions = torch.randn(5, n_seq, 6, 2) if per_member_actions else torch.randn(n_seq, 6, 2)
    assert_fused_rollout_equals_stepping(model, obs0, actions, threads)


def assert_fused_rollout_equals_stepping(model, obs0, actions, threads):
    """The fused inference rollout (on ``threads`` threads) against the training path, one model.step at a time."""
    n_members, (n_seq, obs_dim), n_steps = model.n_members, obs0.shape, actions.shape[-2]
    expected, steps = obs0.expand(n_members, n_seq, obs_dim), []
    for t in range(n_steps):
        expected = model.step(expected, actions[..., t, :].expand(n_members, n_seq, actions.shape[-1]))
        steps.append(expected)
    expected = torch.stack(steps, dim=2).detach()
    previous = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        with torch.inference_mode():
            fused = model.rollout(obs0, actions)
    finally:
        torch.set_num_threads(previous)
    assert fused.shape == (n_members, n_seq, n_steps, obs_dim)
    torch.testing.assert_close(fused, expected, rtol=1e-4, atol=1e-5)


def test_fused_sampled_rollout_draws_the_models_gaussian():
    torch.manual_seed(0)
    model = DynamicsEnsemble(ModelConfig(kind="stochastic", hidden_sizes=(16, 16), n_members=3, sigma_min=0.05), 4, 2)
    obs = torch.randn(300, 4) * 3 + 1
    model.fit_statistics(obs, torch.randn(300, 2) * 0.5, obs + 0.02 * torch.randn(300, 4))
    n = 4000
    obs0, actions = torch.randn(1, 4).expand(n, 4), torch.randn(1, 1, 2).expand(n, 1, 2)
    with torch.inference_mode():
        sampled = model.rollout(obs0, actions, sample=True, generator=torch.Generator().manual_seed(1))[:, :, 0]
        again = model.rollout(obs0, actions, sample=True, generator=torch.Generator().manual_seed(1))[:, :, 0]
        mean, std = model(obs0.expand(3, n, 4), actions[:, 0].expand(3, n, 2))
    torch.testing.assert_close(sampled, again)  # seeded
    scale = model.dt * model.target_norm.std
    z = (sampled - obs0 - model.dt * model.target_norm.denormalize(mean)) / (scale * std)
    assert z.mean().abs() < 0.05 and (z.std() - 1).abs() < 0.05  # standard normal per member and dimension
    assert not torch.allclose(sampled[:, 0], sampled[:, 1])


@pytest.mark.parametrize("kind, sample", [("deterministic", False), ("stochastic", False), ("stochastic", True)])
def test_bf16_rollout_keeps_a_float32_state_close_to_fp32(kind, sample):
    torch.manual_seed(0)
    model = DynamicsEnsemble(ModelConfig(kind=kind, hidden_sizes=(32, 32), n_members=5, sigma_min=0.05), 4, 2)
    obs = torch.randn(300, 4) * 3 + 1
    model.fit_statistics(obs, torch.randn(300, 2) * 0.5, obs + 0.02 * torch.randn(300, 4))
    obs0, actions = torch.randn(64, 4), torch.randn(64, 8, 2)
    with torch.inference_mode():
        fp32 = model.rollout(obs0, actions, sample, torch.Generator().manual_seed(1))
        bf16 = model.rollout(obs0, actions, sample, torch.Generator().manual_seed(1), compute_dtype=torch.bfloat16)
    assert bf16.dtype == torch.float32 and bf16.shape == fp32.shape
    # bf16 keeps 8 bits of mantissa: each step's change is off by about 1%, the float32 state by no more.
    step = (fp32 - torch.cat([obs0[None, :, None].expand(5, 64, 1, 4), fp32[:, :, :-1]], dim=2)).abs().mean()
    assert (bf16 - fp32).abs().mean() < 0.1 * step
    assert not torch.equal(bf16, fp32)


def test_low_precision_rollout_needs_no_grad():
    model, _ = make()
    with pytest.raises(ValueError, match="needs torch.no_grad"):
        model.rollout(torch.zeros(2, 2), torch.zeros(2, 3, 1), compute_dtype=torch.bfloat16)


@pytest.mark.parametrize("kind", ["deterministic", "stochastic"])
def test_refit_statistics_keeps_the_predictions_and_takes_the_new_statistics(kind):
    torch.manual_seed(0)
    model = DynamicsEnsemble(ModelConfig(kind=kind, hidden_sizes=(16, 16), n_members=3, dt=0.05), 3, 2)
    obs, act = torch.randn(400, 3), torch.randn(400, 2)
    model.fit_statistics(obs, act, obs + 0.05 * torch.randn(400, 3))
    x, u = 4 * torch.randn(3, 50, 3), torch.randn(3, 50, 2)
    before = model.step(x, u)
    moved, moved_act = 3 * obs + 2, 0.5 * act - 1  # data of another scale and place
    moved_next = moved + 0.2 * torch.randn(400, 3)
    model.refit_statistics(moved, moved_act, moved_next)
    torch.testing.assert_close(model.step(x, u), before, atol=2e-5, rtol=1e-5)
    fresh = DynamicsEnsemble(model.config, 3, 2)
    fresh.fit_statistics(moved, moved_act, moved_next)
    for name, buffer in fresh.named_buffers():
        torch.testing.assert_close(dict(model.named_buffers())[name], buffer)


def angle_model(kind="deterministic", hidden=(16, 16), members=5, angle_dims=(0, 2)):
    """A model of a 4-entry observation whose entries ``angle_dims`` are unbounded angles (several turns)."""
    torch.manual_seed(0)
    config = ModelConfig(kind=kind, hidden_sizes=hidden, n_members=members, angle_dims=angle_dims, sigma_min=0.05)
    model = DynamicsEnsemble(config, 4, 2)
    obs = torch.randn(300, 4) * 3 + 1
    obs[:, list(angle_dims)] *= 5  # +-15 rad: several turns
    model.fit_statistics(obs, torch.randn(300, 2) * 0.5, obs + 0.02 * torch.randn(300, 4))
    return model


def test_angle_features_are_cos_in_place_and_sin_appended():
    model = angle_model()
    obs = torch.tensor([[0.5, -2.0, 7.0, 3.0]])
    expected = torch.tensor([[math.cos(0.5), -2.0, math.cos(7.0), 3.0, math.sin(0.5), math.sin(7.0)]])
    torch.testing.assert_close(model.features(obs), expected)
    torch.testing.assert_close(model.features(obs.T, dim=0), expected.T)
    assert model.n_features == 6 and model.obs_norm.mean.shape == (6,)
    # The standardiser is fitted on the features: its cosine and sine entries stay within [-1, 1].
    assert model.obs_norm.mean[[0, 2, 4, 5]].abs().max() <= 1


@pytest.mark.parametrize("kind", ["deterministic", "stochastic"])
def test_a_full_turn_of_an_angle_changes_no_prediction_but_the_angle_itself(kind):
    model = angle_model(kind)
    x, u = torch.randn(5, 40, 4), torch.randn(5, 40, 2)
    turned = x.clone()
    turned[..., 0] += 2 * math.pi * 3
    turned[..., 2] -= 2 * math.pi
    rate, std = model(x, u)
    rate_turned, std_turned = model(turned, u)
    torch.testing.assert_close(rate_turned, rate, atol=1e-5, rtol=1e-5)
    if std is not None:
        torch.testing.assert_close(std_turned, std, atol=1e-5, rtol=1e-5)
    # The integrator runs on the raw angle: the next observation keeps the turns.
    torch.testing.assert_close(model.step(turned, u) - turned, model.step(x, u) - x, atol=1e-4, rtol=1e-4)
    plain = DynamicsEnsemble(model.config.replace(angle_dims=()), 4, 2)  # the raw-angle model is not periodic
    plain.fit_statistics(torch.randn(50, 4), torch.randn(50, 2), torch.randn(50, 4))
    assert not torch.allclose(plain(turned, u)[0], plain(x, u)[0], atol=1e-3)


@pytest.mark.parametrize(
    "kind, threads, n_seq", [("deterministic", 2, 64), ("deterministic", 1, 7), ("stochastic", 2, 64)]
)
def test_fused_rollout_with_angle_inputs_equals_stepping_the_model(kind, threads, n_seq):
    model = angle_model(kind, hidden=(32, 32))
    assert_fused_rollout_equals_stepping(model, torch.randn(n_seq, 4) * 10, torch.randn(n_seq, 6, 2), threads)


def test_refit_statistics_with_angle_inputs_keeps_the_predictions():
    model = angle_model()
    x, u = 4 * torch.randn(5, 50, 4), torch.randn(5, 50, 2)
    before = model.step(x, u)
    obs = 2 * torch.randn(400, 4) + 3
    model.refit_statistics(obs, torch.randn(400, 2) - 1, obs + 0.1 * torch.randn(400, 4))
    torch.testing.assert_close(model.step(x, u), before, atol=2e-5, rtol=1e-5)


def test_angle_dims_config_validation_and_record():
    assert "angle_dims" not in ModelConfig().to_dict()  # records from before angle_dims still match
    config = ModelConfig(angle_dims=[0])
    assert config.angle_dims == (0,) and ModelConfig.from_dict(config.to_dict()) == config
    with pytest.raises(ValueError, match="distinct indices >= 0"):
        ModelConfig(angle_dims=(1, 1))
    with pytest.raises(ValueError, match="distinct indices >= 0"):
        ModelConfig(angle_dims=(-1,))
    with pytest.raises(ValueError, match=r"indexes past the observation's 4 entries"):
        DynamicsEnsemble(ModelConfig(angle_dims=(4,)), 4, 1)


def fast_model(**config_fields):
    """A 4-entry model whose rate head is scaled up, so unconstrained predictions leave any range within a few
    steps; ``config_fields`` set its constraints."""
    torch.manual_seed(0)
    model = DynamicsEnsemble(ModelConfig(hidden_sizes=(16, 16), dt=0.05, **config_fields), 4, 2)
    with torch.no_grad():
        model.head.weight.mul_(20)
        model.head.bias.add_(5)
    return model


def limited_model(limits=((0, -0.5, 0.5), (2, 0.0, 1.0)), angle_dims=()):
    """A fast model whose clipped entries are ``limits``."""
    return fast_model(position_limits=limits, angle_dims=angle_dims)


@pytest.mark.parametrize("threads, n_seq", [(2, 64), (1, 7)])
def test_predictions_of_limited_positions_stay_in_their_range_and_the_rest_is_unchanged(threads, n_seq):
    model = limited_model()
    obs0, actions = torch.rand(n_seq, 4) * 0.4, torch.randn(n_seq, 8, 2)
    free = DynamicsEnsemble(model.config.replace(position_limits=()), 4, 2)
    free.load_state_dict(model.state_dict())
    with torch.inference_mode():
        clipped, unclipped = model.rollout(obs0, actions), free.rollout(obs0, actions)
    # Without the clip both entries leave their range (the test can fail); with it neither does.
    assert unclipped[..., 0].abs().max() > 0.6 and (unclipped[..., 2] > 1.1).any()
    assert clipped[..., 0].abs().max() <= 0.5 and clipped[..., 2].min() >= 0 and clipped[..., 2].max() <= 1
    # The first step is the unclipped one, clipped: the other entries are the same numbers.
    first = unclipped[:, :, 0].clone()
    first[..., 0].clamp_(-0.5, 0.5)
    first[..., 2].clamp_(0.0, 1.0)
    torch.testing.assert_close(clipped[:, :, 0], first)
    assert_fused_rollout_equals_stepping(model, obs0, actions, threads)


def test_position_limits_are_checked_against_the_model():
    with pytest.raises(ValueError, match="needs low < high"):
        ModelConfig(position_limits=((0, 1.0, 1.0),))
    with pytest.raises(ValueError, match="distinct indices"):
        ModelConfig(position_limits=((0, -1.0, 1.0), (0, -2.0, 2.0)))
    with pytest.raises(ValueError, match=r"entries \[1\] are in both angle_dims"):
        ModelConfig(position_limits=((1, -1.0, 1.0),), angle_dims=(1,))
    with pytest.raises(ValueError, match="indexes past the observation's 4 entries"):
        DynamicsEnsemble(ModelConfig(position_limits=((4, -1.0, 1.0),)), 4, 2)
    # Recorded only where set (older records still match) and read back from JSON's lists.
    assert "position_limits" not in ModelConfig().to_dict()
    config = ModelConfig(position_limits=((0, -1.8, 1.8),))
    assert ModelConfig.from_dict(json.loads(config.to_json())) == config


def paired_model(pairs=((0, 2),)):
    """A fast model whose (cos, sin) pairs are ``pairs``."""
    return fast_model(unit_pairs=pairs)


@pytest.mark.parametrize("threads, n_seq, pairs", [(2, 64, ((0, 2),)), (1, 7, ((0, 2),)), (2, 64, ((3, 0), (1, 2)))])
def test_predicted_cosine_sine_pairs_stay_on_the_unit_circle_and_the_rest_is_unchanged(threads, n_seq, pairs):
    model = paired_model(pairs)
    obs0 = torch.rand(n_seq, 4)
    for i, j in pairs:
        angle = torch.rand(n_seq) * 6.28
        obs0[:, i], obs0[:, j] = angle.cos(), angle.sin()
    actions = torch.randn(n_seq, 8, 2)
    free = DynamicsEnsemble(model.config.replace(unit_pairs=()), 4, 2)
    free.load_state_dict(model.state_dict())
    with torch.inference_mode():
        projected, unprojected = model.rollout(obs0, actions), free.rollout(obs0, actions)
    first = unprojected[:, :, 0].clone()
    for i, j in pairs:
        # Without the projection each pair leaves the circle (the test can fail); with it every step is on it.
        assert (torch.hypot(unprojected[..., i], unprojected[..., j]) - 1).abs().max() > 0.5
        torch.testing.assert_close(torch.hypot(projected[..., i], projected[..., j]), torch.ones(projected.shape[:-1]))
        first[..., [i, j]] /= torch.hypot(first[..., i], first[..., j])[..., None]
    # The first step is the unprojected one scaled onto the circle: its direction and the other entries kept.
    torch.testing.assert_close(projected[:, :, 0], first)
    assert_fused_rollout_equals_stepping(model, obs0, actions, threads)


def test_constraints_pass_gradients_to_the_unconstrained_prediction():
    # The multi-step loss trains through the clip and the projection: inside its range a clipped entry and a
    # projected pair carry the gradient of the network's prediction, a clipped-away entry none.
    model = fast_model(position_limits=((1, -1.0, 1.0), (3, -1.0, 1.0)), unit_pairs=((0, 2),))
    raw = torch.tensor([[0.6, 0.5, 0.8, 3.0]], requires_grad=True)
    constrained = model.constrain(raw)
    torch.testing.assert_close(constrained.detach(), torch.tensor([[0.6, 0.5, 0.8, 1.0]]))
    (gradient,) = torch.autograd.grad(constrained.sum(), raw)
    # d/dx of (x + y) / hypot(x, y) at (0.6, 0.8): y * (y - x) / r^3 = 0.16, x * (x - y) / r^3 = -0.12.
    torch.testing.assert_close(gradient, torch.tensor([[0.16, 1.0, -0.12, 0.0]]))


def test_unit_pairs_are_checked_and_saved(tmp_path):
    with pytest.raises(ValueError, match="pairs of distinct indices"):
        ModelConfig(unit_pairs=((0, 0),))
    with pytest.raises(ValueError, match="pairs of distinct indices"):
        ModelConfig(unit_pairs=((0, 1), (1, 2)))
    with pytest.raises(ValueError, match=r"entries \[1\] are in unit_pairs"):
        ModelConfig(unit_pairs=((1, 2),), position_limits=((1, -1.0, 1.0),))
    with pytest.raises(ValueError, match="indexes past the observation's 4 entries"):
        DynamicsEnsemble(ModelConfig(unit_pairs=((2, 4),)), 4, 2)
    assert "unit_pairs" not in ModelConfig().to_dict()
    config = ModelConfig(unit_pairs=((1, 2),))
    assert ModelConfig.from_dict(json.loads(config.to_json())) == config
    model = paired_model()
    save_model(model, tmp_path / "model.pt", {"task": "test"})
    loaded, _ = load_model(tmp_path)
    assert loaded.config.unit_pairs == ((0, 2),)


def test_a_saved_model_keeps_its_position_limits(tmp_path):
    model = limited_model()
    save_model(model, tmp_path / "model.pt", {"task": "test"})
    loaded, _ = load_model(tmp_path)
    assert loaded.config.position_limits == ((0, -0.5, 0.5), (2, 0.0, 1.0))
    obs0, actions = torch.rand(16, 4) * 0.4, torch.randn(16, 8, 2)
    with torch.inference_mode():
        torch.testing.assert_close(loaded.rollout(obs0, actions), model.rollout(obs0, actions))
