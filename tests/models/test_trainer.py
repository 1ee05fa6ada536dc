import contextlib
import math
import subprocess

import pytest
import torch

from mbrl_gym.models import (
    ModelConfig,
    TrainingConfig,
    TrainingDivergedError,
    evaluate_model,
    load_model,
    train_model,
)
from mbrl_gym.models import trainer as trainer_module
from mbrl_gym.models.data import WindowSource
from mbrl_gym.models.metrics import log_likelihood, trajectory_mse
from mbrl_gym.models.trainer import Trainer, WindowSampler

from .linear_system import oscillator

MODEL = ModelConfig(hidden_sizes=(32, 32), n_members=3, dt=0.01)


def training(**kw):
    base = dict(n_updates=60, eval_every=20, batch_size=64, learning_rate=3e-3, trajectory_horizon_s=0.2)
    return TrainingConfig(**{**base, **kw})


@contextlib.contextmanager
def interrupted_after(monkeypatch, n_batches):
    """Training is killed (KeyboardInterrupt) when it draws batch ``n_batches + 1``; undone on leaving."""
    calls = {"n": 0}
    original = trainer_module.WindowSampler.sample

    def crash(self, *args, **kwargs):
        calls["n"] += 1
        if calls["n"] > n_batches:
            raise KeyboardInterrupt
        return original(self, *args, **kwargs)

    monkeypatch.setattr(trainer_module.WindowSampler, "sample", crash)
    try:
        yield
    finally:
        monkeypatch.setattr(trainer_module.WindowSampler, "sample", original)


@pytest.fixture(scope="module")
def data():
    return oscillator(9, 120, seed=0), oscillator(3, 120, seed=1)  # train, test: separate episodes


def test_training_learns_the_linear_system_and_reports_metrics(data):
    train, test = data
    untrained = trainer_module.DynamicsEnsemble(MODEL, 2, 1)
    untrained.fit_statistics(*train.transitions())
    before = evaluate_model(untrained, test, 0.2)["trajectory_mse"]
    result = train_model(
        train, test, MODEL, training(n_updates=300, eval_every=100, multi_step_horizon=3), progress=False
    )
    after = result.history[-1]
    assert len(after["trajectory_mse_members"]) == 3 and after["trajectory_steps"] == 20
    assert min(h["trajectory_mse"] for h in result.history) < 0.2 * before
    assert result.best_update in {h["update"] for h in result.history}
    assert result.samples_per_s > 0


def test_trajectory_mse_per_dimension_is_the_offset_of_the_one_dimension_that_differs(data):
    train, _ = data
    model = trainer_module.DynamicsEnsemble(MODEL, 2, 1)
    model.fit_statistics(*train.transitions())
    torch.manual_seed(0)
    start, actions = torch.randn(16, 2), torch.rand(16, 5, 1) * 2 - 1
    with torch.inference_mode():
        predicted = model.rollout(start, actions).mean(0)
    offset = torch.tensor([0.0, 0.3])  # dimension 1 is off by 0.3 at every step, dimension 0 exact
    windows = torch.cat([start[:, None], predicted + offset], dim=1)
    mse = trajectory_mse(model, windows, actions, chunk=5)  # chunks of 5, 5, 5, 1 windows
    expected = 0.3**2 / float(model.obs_var[1])
    assert mse["dims"] == pytest.approx([0.0, expected], abs=1e-9 + 1e-5 * expected)
    assert mse["ensemble"] == pytest.approx(expected / 2, rel=1e-5)


def test_stochastic_model_reports_log_likelihood(data):
    train, test = data
    config = MODEL.replace(kind="stochastic")
    untrained = trainer_module.DynamicsEnsemble(config, 2, 1)
    untrained.fit_statistics(*train.transitions())
    result = train_model(train, test, config, training(n_updates=200, eval_every=100), progress=False)
    assert all(math.isfinite(h["log_likelihood"]) for h in result.history)
    # On the data it was fitted to, the likelihood rises far above the untrained model's.
    fitted, before = (log_likelihood(m, *train.transitions()) for m in (result.model, untrained))
    assert fitted > before + 1.0


def test_checkpoint_round_trip_and_corrupt_files(data, tmp_path):
    train, test = data
    result = train_model(train, test, MODEL, training(), out_dir=tmp_path / "run", meta={"task": "toy"}, progress=False)
    model, meta = load_model(tmp_path / "run")
    assert meta["task"] == "toy" and meta["action_substeps"] == 1 and meta["data_dt"] == 0.01
    obs, act = test.windows(5, max_windows=10)
    torch.testing.assert_close(model.rollout(obs[:, 0], act), result.model.rollout(obs[:, 0], act))
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="not a readable"):
        load_model(bad)
    torch.save({"format": "something-else"}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match="not an mbrl_gym dynamics model"):
        load_model(tmp_path / "other.pt")
    with pytest.raises(FileNotFoundError):
        load_model(tmp_path / "missing.pt")


def test_killed_training_resumes_to_the_same_result(data, tmp_path, monkeypatch):
    train, test = data
    full = train_model(train, test, MODEL, training(), out_dir=tmp_path / "a", progress=False)

    with interrupted_after(monkeypatch, 30), pytest.raises(KeyboardInterrupt):
        train_model(train, test, MODEL, training(), out_dir=tmp_path / "b", progress=False)
    resumed = train_model(train, test, MODEL, training(), out_dir=tmp_path / "b", progress=False)
    assert [h["update"] for h in resumed.history] == [20, 40, 60]
    for name, value in full.model.state_dict().items():
        torch.testing.assert_close(resumed.model.state_dict()[name], value)
    with pytest.raises(ValueError, match="another configuration") as error:
        train_model(train, test, MODEL, training(learning_rate=1e-4), out_dir=tmp_path / "b", progress=False)
    assert "(training.learning_rate: 0.003 -> 0.0001); use a new folder" in str(error.value)


def test_a_finished_run_given_more_updates_continues_to_the_longer_runs_result(data, tmp_path):
    train, test = data
    longer = train_model(train, test, MODEL, training(), out_dir=tmp_path / "a", progress=False)
    n_updates = training().n_updates
    short = training(n_updates=n_updates // 3 * 2)
    train_model(train, test, MODEL, short, out_dir=tmp_path / "b", progress=False)
    extended = train_model(train, test, MODEL, training(), out_dir=tmp_path / "b", progress=False)
    assert [h["update"] for h in extended.history] == [h["update"] for h in longer.history]
    for name, value in longer.model.state_dict().items():
        torch.testing.assert_close(extended.model.state_dict()[name], value)
    # A horizon spread over n_updates would have given the first updates other horizons: not the same run.
    linear = training(multi_step_horizon=3, horizon_schedule="linear", n_updates=n_updates // 3 * 2)
    train_model(train, test, MODEL, linear, out_dir=tmp_path / "c", progress=False)
    with pytest.raises(ValueError, match="another configuration") as error:
        train_model(train, test, MODEL, linear.replace(n_updates=n_updates), out_dir=tmp_path / "c", progress=False)
    assert "training.n_updates" in str(error.value)


def test_nan_loss_stops_with_a_clear_error_and_keeps_the_last_good_model(data, tmp_path, monkeypatch):
    train, test = data
    calls = {"n": 0}
    original = trainer_module.multi_step_loss

    def nan_after_25(*args, **kwargs):
        calls["n"] += 1
        loss = original(*args, **kwargs)
        return loss * float("nan") if calls["n"] > 25 else loss

    monkeypatch.setattr(trainer_module, "multi_step_loss", nan_after_25)
    with pytest.raises(TrainingDivergedError, match="diverged at update 25"):
        train_model(train, test, MODEL, training(), out_dir=tmp_path / "run", progress=False)
    model, meta = load_model(tmp_path / "run")
    assert meta["update"] == 20 and all(torch.isfinite(p).all() for p in model.parameters())


def test_the_default_sampler_and_the_trainer_hooks(data):
    train, test = data
    sampler = WindowSampler(train, 3, torch.device("cpu"))
    assert isinstance(sampler, WindowSource)
    obs, act = sampler.sample(2, 5, 3, torch.Generator().manual_seed(0))
    assert obs.shape == (2, 5, 4, 2) and act.shape == (2, 5, 3, 1)
    # Every drawn window is a slice of one episode: its observations and actions line up.
    for o, a in zip(obs.reshape(-1, 4, 2), act.reshape(-1, 3, 1), strict=True):
        episode = next(i for i, e in enumerate(train.observations) if (torch.from_numpy(e) == o[0]).all(-1).any())
        s = int((torch.from_numpy(train.observations[episode]) == o[0]).all(-1).nonzero()[0])
        torch.testing.assert_close(o, torch.from_numpy(train.observations[episode][s : s + 4]))
        torch.testing.assert_close(a, torch.from_numpy(train.actions[episode][s : s + 3]))

    class OneStep(Trainer):
        """A subclass changes the loss through its hook: the 1-step loss at every update."""

        def _loss(self, obs, act, horizon):
            self.horizons.append(horizon)
            return super()._loss(obs[:, :, :2], act[:, :, :1], 1)

    trainer = OneStep(train, test, MODEL, training(n_updates=4, eval_every=2, multi_step_horizon=3))
    trainer.horizons = []
    result = trainer.fit(progress=False)
    assert trainer.horizons == [3] * 4 and [h["update"] for h in result.history] == [2, 4]
    assert result.best is next(h for h in result.history if h["update"] == result.best_update)


def test_bad_inputs(data):
    train, test = data
    with pytest.raises(ValueError, match="whole multiple"):
        train_model(train, test, MODEL.replace(dt=0.015), training(), progress=False)
    with pytest.raises(ValueError, match="NaN"):
        obs = [o.copy() for o in train.observations]
        obs[0][3, 0] = float("nan")
        type(train)(obs, train.actions, train.dt)
    with pytest.raises(ValueError, match="horizon_schedule"):
        TrainingConfig(horizon_schedule="cosine")
    schedule = TrainingConfig(multi_step_horizon=5, horizon_schedule="linear", n_updates=100)
    assert [schedule.horizon_at(u) for u in (0, 19, 20, 50, 99)] == [1, 1, 2, 3, 5]


def test_coarser_model_step_subsamples_the_data(data):
    train, test = data
    result = train_model(train, test, MODEL.replace(dt=0.02), training(n_updates=20, eval_every=20), progress=False)
    assert result.history[-1]["trajectory_steps"] == 10  # 0.2 s at 0.02 s per model step
    coarse = train.subsample(2)
    assert coarse.dt == 0.02 and len(coarse.actions[0]) == len(train.actions[0]) // 2
    torch.testing.assert_close(torch.from_numpy(coarse.actions[0][0]), torch.from_numpy(train.actions[0][:2].mean(0)))


def test_a_truncated_training_state_or_best_model_is_named_with_what_to_do(data, tmp_path):
    train, test = data
    out = tmp_path / "run"
    config = training(n_updates=20, eval_every=20)
    train_model(train, test, MODEL, config, out_dir=out, progress=False)
    state, best = out / "training_state.pt", out / "model.pt"
    good_state = state.read_bytes()
    state.write_bytes(good_state[:200])  # a copy cut short
    with pytest.raises(ValueError, match=r"training_state\.pt is not a readable training state \(") as error:
        train_model(train, test, MODEL, config, out_dir=out, progress=False)
    assert str(error.value).endswith(
        "delete it to start this training over (model.pt is replaced at the first validation)"
    )
    assert "\n" not in str(error.value)
    state.write_bytes(good_state)
    best.write_bytes(best.read_bytes()[:200])
    with pytest.raises(ValueError, match=r"model\.pt is not a readable .*; delete it and training_state\.pt to start"):
        train_model(train, test, MODEL, config, out_dir=out, progress=False)
    state.unlink()
    best.unlink()  # as the message says: the run starts over
    assert train_model(train, test, MODEL, config, out_dir=out, progress=False).history


def test_a_device_the_machine_lacks_is_refused_before_the_folder_is_made(data, tmp_path, monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    train, test = data
    with pytest.raises(ValueError, match=r"TrainingConfig.device='cuda': no CUDA device is available"):
        train_model(train, test, MODEL, training(device="cuda"), out_dir=tmp_path / "run", progress=False)
    assert not (tmp_path / "run").exists()


def test_an_out_dir_that_is_a_file_is_refused(data, tmp_path):
    train, test = data
    (tmp_path / "run").write_text("")
    with pytest.raises(ValueError, match="output folder .*run' is a file, not a folder"):
        train_model(train, test, MODEL, training(), out_dir=tmp_path / "run", progress=False)


def test_warm_start_begins_where_the_previous_model_ended_and_never_ends_worse(data):
    train, test = data
    first = train_model(train, test, MODEL, training(n_updates=200, eval_every=50), progress=False)
    # Half the data: new statistics, which refit_statistics absorbs without changing the predictions.
    half = type(train)(train.observations[:4], train.actions[:4], train.dt)
    trainer = Trainer(half, test, MODEL, training(n_updates=40, eval_every=20, seed=1), warm_start=first.model)
    obs, act = test.windows(1)
    x, u = obs[:, 0].expand(3, -1, -1), act[:, 0].expand(3, -1, -1)  # every member on every window
    torch.testing.assert_close(trainer.model.step(x, u), first.model.step(x, u), atol=1e-5, rtol=1e-5)
    baseline = evaluate_model(trainer.model, test, 0.2)["trajectory_mse"]  # normalised by the new statistics
    result = trainer.fit(progress=False)
    start = result.history[0]
    assert start["update"] == 0 and "train_loss" not in start
    assert start["trajectory_mse"] == pytest.approx(baseline, rel=1e-6)
    assert result.best["trajectory_mse"] <= start["trajectory_mse"]
    other = ModelConfig(hidden_sizes=(16,), n_members=3, dt=0.01)
    with pytest.raises(ValueError, match="warm-start from a model of the same configuration"):
        Trainer(train, test, other, training(), warm_start=first.model)


def test_patience_stops_after_validations_without_improvement(data):
    train, test = data
    # A learning rate this small cannot beat a converged warm start: patience 2 stops two validations in.
    first = train_model(train, test, MODEL, training(n_updates=300, eval_every=100), progress=False)
    slow = training(n_updates=1000, eval_every=10, learning_rate=1e-9, patience=2)
    result = Trainer(train, test, MODEL, slow, warm_start=first.model).fit(progress=False)
    assert result.best_update == 0
    assert [row["update"] for row in result.history] == [0, 10, 20]
    with pytest.raises(ValueError, match="patience"):
        training(patience=0)


def test_keep_last_returns_and_saves_the_final_weights(data, tmp_path):
    train, test = data
    first = train_model(train, test, MODEL, training(n_updates=300, eval_every=100), progress=False)
    # A step size this large makes a converged warm start worse: "best" would return update 0's weights.
    config = training(n_updates=40, eval_every=20, learning_rate=1.0, keep="last")
    result = Trainer(train, test, MODEL, config, warm_start=first.model).fit(tmp_path / "run", progress=False)
    assert [row["update"] for row in result.history] == [0, 20, 40]
    assert result.history[-1]["trajectory_mse"] > result.history[0]["trajectory_mse"]
    assert result.best_update == 40 and result.best is result.final
    saved, _ = load_model(tmp_path / "run" / "model.pt")
    final = result.model.state_dict()
    for name, value in saved.state_dict().items():
        assert torch.equal(value, final[name]), name
    assert TrainingConfig.from_dict(config.to_dict()).keep == "last" and "keep" not in training().to_dict()
    with pytest.raises(ValueError, match="patience=None with keep='last'"):
        training(keep="last", patience=2)
    with pytest.raises(ValueError, match="keep must be one of 'best', 'last'"):
        training(keep="final")


def test_a_folder_in_use_by_another_training_run_is_refused(data, tmp_path):
    train, test = data
    out = tmp_path / "run"
    out.mkdir()
    other = subprocess.Popen(["sleep", "30"])
    try:
        (out / ".lock").write_text(str(other.pid))
        with pytest.raises(ValueError, match=rf"in use by another training run process \(pid {other.pid}\)"):
            train_model(train, test, MODEL, training(), out_dir=out, progress=False)
    finally:
        other.kill()
        other.wait()
    assert not (out / "model.pt").exists()
    train_model(train, test, MODEL, training(), out_dir=out, progress=False)
    assert (out / "model.pt").exists() and not (out / ".lock").exists()


def test_test_shares_validate_on_the_weighted_mean_of_each_sets_metrics(data):
    train, test = data
    # Two held-out sets from different starts: the oscillator's own test episodes and ones driven twice as hard.
    hard = type(test)([o * 2 for o in test.observations], [a * 2 for a in test.actions], test.dt)
    shares = [(test, 0.25), (hard, 0.75)]
    result = Trainer(train, test, MODEL, training(), test_shares=shares).fit(progress=False)
    parts = [(evaluate_model(result.model, part, 0.2), w) for part, w in shares]
    best = result.best
    expected = 0.25 * parts[0][0]["trajectory_mse"] + 0.75 * parts[1][0]["trajectory_mse"]
    assert best["trajectory_mse"] == pytest.approx(expected, rel=1e-5)
    assert best["one_step_mse_members"] == pytest.approx(
        [0.25 * a + 0.75 * b for a, b in zip(*(p[0]["one_step_mse_members"] for p in parts), strict=True)], rel=1e-5
    )
    pooled = evaluate_model(result.model, test, 0.2)["trajectory_mse"]
    assert best["trajectory_mse"] != pytest.approx(pooled, rel=1e-3)  # not the plain test set's
    with pytest.raises(ValueError, match="weights must be > 0 and sum to 1"):
        Trainer(train, test, MODEL, training(), test_shares=[(test, 0.5), (hard, 0.6)])


def test_learning_rate_warmup_ramps_linearly_and_is_recorded_only_when_set():
    config = training(learning_rate=1e-3, warmup_updates=4)
    assert [config.learning_rate_at(u) for u in range(6)] == pytest.approx([2.5e-4, 5e-4, 7.5e-4, 1e-3, 1e-3, 1e-3])
    assert training().learning_rate_at(0) == 3e-3
    assert config.to_dict()["warmup_updates"] == 4 and "warmup_updates" not in training().to_dict()
    assert TrainingConfig.from_dict(config.to_dict()) == config
    with pytest.raises(ValueError, match="warmup_updates must be >= 0"):
        training(warmup_updates=-1)


def test_a_warm_started_adams_first_step_moves_each_weight_by_the_warmed_up_rate(data):
    # Adam's first step is lr * g / (|g| + eps): about lr for every weight with a gradient, whatever its size,
    # which is why a trained model is knocked off its minimum by a fresh optimiser at full rate.
    train, test = data
    first = train_model(train, test, MODEL, training(n_updates=40, eval_every=20), progress=False)
    moves = {}
    for warmup in (0, 10):
        trainer = Trainer(train, test, MODEL, training(warmup_updates=warmup, seed=1), warm_start=first.model)
        before = [p.detach().clone() for p in trainer.model.parameters()]
        trainer._step(1)
        steps = torch.cat(
            [(p.detach() - b).abs().flatten() for p, b in zip(trainer.model.parameters(), before, strict=True)]
        )
        moves[warmup] = steps[steps > 0]
    assert moves[0].max().item() == pytest.approx(3e-3, rel=1e-3)
    assert moves[10].max().item() == pytest.approx(3e-4, rel=1e-3)
    assert torch.median(moves[0]).item() > 0.9 * 3e-3  # nearly every weight takes the full step


def test_a_run_killed_during_the_warmup_resumes_to_the_same_result(data, tmp_path, monkeypatch):
    train, test = data
    config = training(warmup_updates=50)
    full = train_model(train, test, MODEL, config, out_dir=tmp_path / "a", progress=False)
    with interrupted_after(monkeypatch, 30), pytest.raises(KeyboardInterrupt):
        train_model(train, test, MODEL, config, out_dir=tmp_path / "b", progress=False)
    resumed = train_model(train, test, MODEL, config, out_dir=tmp_path / "b", progress=False)
    for name, value in full.model.state_dict().items():
        torch.testing.assert_close(resumed.model.state_dict()[name], value)
    plain = train_model(train, test, MODEL, training(), progress=False)
    assert not torch.equal(plain.model.state_dict()["hidden.0.weight"], full.model.state_dict()["hidden.0.weight"])


def test_weight_averaging_keeps_the_moving_average_of_the_weights(data):
    # The average after each update, computed here from the raw weights the optimiser produced.
    train, test = data
    decay = 0.8
    trainer = Trainer(train, test, MODEL, training(n_updates=5, eval_every=5, weight_averaging=decay))
    expected = [p.detach().clone() for p in trainer.model.parameters()]
    for _ in range(5):
        trainer._step(1)
        expected = [
            decay * e + (1 - decay) * p.detach() for e, p in zip(expected, trainer.model.parameters(), strict=True)
        ]
    assert trainer.averaged is not None
    for average, value in zip(trainer.averaged.parameters(), expected, strict=True):
        torch.testing.assert_close(average, value)
    # What is validated and kept is the average, not the raw weights.
    metrics = trainer._validate(5)
    assert metrics["trajectory_mse"] == pytest.approx(evaluate_model(trainer.averaged, test, 0.2)["trajectory_mse"])
    assert metrics["trajectory_mse"] != pytest.approx(evaluate_model(trainer.model, test, 0.2)["trajectory_mse"])


def test_weight_averaging_returns_and_saves_the_average_and_resumes_to_the_same_result(data, tmp_path, monkeypatch):
    train, test = data
    config = training(weight_averaging=0.9, keep="last")
    full = train_model(train, test, MODEL, config, out_dir=tmp_path / "a", progress=False)
    saved = load_model(tmp_path / "a")[0]
    for name, value in full.model.state_dict().items():
        torch.testing.assert_close(saved.state_dict()[name], value)
    with interrupted_after(monkeypatch, 30), pytest.raises(KeyboardInterrupt):
        train_model(train, test, MODEL, config, out_dir=tmp_path / "b", progress=False)
    resumed = train_model(train, test, MODEL, config, out_dir=tmp_path / "b", progress=False)
    for name, value in full.model.state_dict().items():
        torch.testing.assert_close(resumed.model.state_dict()[name], value)
    raw = train_model(train, test, MODEL, training(keep="last"), progress=False)  # same seed, same raw path
    assert not torch.equal(raw.model.state_dict()["head.weight"], full.model.state_dict()["head.weight"])
    with pytest.raises(ValueError, match=r"weight_averaging is the moving average's decay per update, in \[0, 1\)"):
        training(weight_averaging=1.0)
    assert "weight_averaging" not in training().to_dict() and config.to_dict()["weight_averaging"] == 0.9


def test_a_warm_started_average_starts_at_the_warm_start(data):
    train, test = data
    first = train_model(train, test, MODEL, training(n_updates=40, eval_every=20), progress=False)
    trainer = Trainer(train, test, MODEL, training(weight_averaging=0.99), warm_start=first.model)
    start = trainer._validate(0)["trajectory_mse"]
    assert start == pytest.approx(evaluate_model(trainer.model, test, 0.2)["trajectory_mse"], rel=1e-6)
