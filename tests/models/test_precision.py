"""Mixed precision (bf16 autocast, fp32 master weights) and the fused update."""

import pytest
import torch

from mbrl_gym.models import ModelConfig, TrainingConfig, load_model, train_model
from mbrl_gym.models import precision as precision_module
from mbrl_gym.models.precision import resolve_precision
from mbrl_gym.models.trainer import STATE_FILE, Trainer

from .linear_system import oscillator

MODEL = ModelConfig(hidden_sizes=(16, 16), n_members=2, dt=0.01)
CPU = torch.device("cpu")


def training(**kw):
    base = dict(n_updates=20, eval_every=10, batch_size=32, learning_rate=3e-3, trajectory_horizon_s=0.1)
    return TrainingConfig(**{**base, "device": "cpu", **kw})


@pytest.fixture(scope="module")
def data():
    return oscillator(4, 60, seed=0), oscillator(2, 60, seed=1)


def test_auto_picks_bf16_only_for_wide_networks_on_native_bf16(monkeypatch):
    monkeypatch.setattr(precision_module, "native_bf16", lambda device: True)
    assert resolve_precision("auto", CPU, (512, 512)) == "bf16"
    assert resolve_precision("auto", CPU, (128, 128)) == "fp32"  # too small to pay
    monkeypatch.setattr(precision_module, "native_bf16", lambda device: False)
    assert resolve_precision("auto", CPU, (512, 512)) == "fp32"  # emulated bf16 is slower
    assert resolve_precision("bf16", CPU, (16,)) == "bf16" and resolve_precision("fp32", CPU, (512,)) == "fp32"


def test_a_precision_that_does_not_exist_names_the_field():
    with pytest.raises(ValueError, match="TrainingConfig.precision"):
        TrainingConfig(precision="fp16")


def test_bf16_training_learns_keeps_fp32_weights_and_saves_fp32(data, tmp_path):
    train, test = data
    result = train_model(train, test, MODEL, training(precision="bf16", n_updates=60), tmp_path / "m", progress=False)
    assert all(p.dtype == torch.float32 for p in result.model.parameters())
    assert result.history[-1]["trajectory_mse"] < result.history[0]["trajectory_mse"]
    model, _ = load_model(tmp_path / "m")
    assert all(t.dtype == torch.float32 for t in model.state_dict().values())
    assert torch.load(tmp_path / "m" / STATE_FILE, weights_only=False)["precision"] == "bf16"


def test_a_resumed_auto_run_keeps_the_precision_it_started_with(data, tmp_path, monkeypatch):
    train, test = data
    monkeypatch.setattr(precision_module, "native_bf16", lambda device: True)
    wide = MODEL.replace(hidden_sizes=(256,))
    Trainer(train, test, wide, training(precision="auto", n_updates=10)).fit(tmp_path / "m", progress=False)
    monkeypatch.setattr(precision_module, "native_bf16", lambda device: False)
    resumed = Trainer(train, test, wide, training(precision="auto", n_updates=10, learning_rate=1e-4))
    assert resumed.precision == "fp32"  # what this machine would pick afresh
    with pytest.raises(ValueError, match="learning_rate"):  # the guard still names real changes
        resumed.fit(tmp_path / "m", progress=False)
    same = Trainer(train, test, wide, training(precision="auto", n_updates=10))
    same.fit(tmp_path / "m", progress=False)
    assert same.precision == "bf16"


def test_a_state_written_before_precision_existed_resumes_as_fp32(data, tmp_path):
    train, test = data
    Trainer(train, test, MODEL, training()).fit(tmp_path / "m", progress=False)
    state = torch.load(tmp_path / "m" / STATE_FILE, weights_only=False)
    for name in ("precision", "fused_update"):
        del state["configs"]["training"][name]
    del state["precision"]
    torch.save(state, tmp_path / "m" / STATE_FILE)
    resumed = Trainer(train, test, MODEL, training())
    resumed.fit(tmp_path / "m", progress=False)
    assert resumed.precision == "fp32" and resumed.update == 20


def test_the_fused_update_is_deterministic_and_the_same_algorithm(data):
    train, test = data
    fused = [train_model(train, test, MODEL, training(fused_update=True), progress=False) for _ in range(2)]
    plain = train_model(train, test, MODEL, training(), progress=False)
    for name, value in fused[0].model.state_dict().items():
        assert torch.equal(value, fused[1].model.state_dict()[name]), name
        torch.testing.assert_close(value, plain.model.state_dict()[name], rtol=1e-3, atol=1e-4)


def test_train_model_cli_passes_precision_and_the_fused_update(tmp_path, monkeypatch):
    from mbrl_gym import cli
    from mbrl_gym.models import fit

    seen = {}

    def fake_train(dataset, **kw):
        seen.update(kw["training_overrides"])
        raise SystemExit(0)

    monkeypatch.setattr(fit, "train_from_dataset", fake_train)
    with pytest.raises(SystemExit):
        cli.main(
            ["train-model", "--dataset", "x", "--out", str(tmp_path / "m"), "--precision", "bf16", "--fused-update"]
        )
    assert seen["precision"] == "bf16" and seen["fused_update"] is True
    seen.clear()
    with pytest.raises(SystemExit):
        cli.main(["train-model", "--dataset", "x", "--out", str(tmp_path / "n")])
    assert "precision" not in seen and "fused_update" not in seen  # the config's defaults
