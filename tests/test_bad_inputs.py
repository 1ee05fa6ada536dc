"""Bad inputs at the command line: one line on stderr, exit status 2, and nothing written.

Each test names the input a user gave and checks the answer against what the input was, and that the
``--out`` folder it named was not created (every argument is checked before anything touches the disk).
"""

import os
from pathlib import Path

import pytest
import torch

from mbrl_gym.cli import main
from mbrl_gym.common.device import resolve_device
from mbrl_gym.common.io import check_out_dir, make_out_dir

FAST = ["--no-progress", "--threads", "1"]


@pytest.fixture(autouse=True)
def _keep_threads(monkeypatch):
    """The commands set this process's threads (``--threads``); put them back for the tests that follow."""
    threads = torch.get_num_threads()
    for name in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        monkeypatch.setenv(name, os.environ.get(name, "1"))
    yield
    torch.set_num_threads(threads)


@pytest.fixture
def cartpole_model(tmp_path):
    """A tiny (untrained) cartpole-swingup model folder: 5 observations, 1 action."""
    from mbrl_gym.models import DynamicsEnsemble, ModelConfig, save_model

    torch.manual_seed(0)
    model = DynamicsEnsemble(ModelConfig(hidden_sizes=(8,), n_members=2, dt=0.01), 5, 1)
    obs = torch.randn(50, 5)
    model.fit_statistics(obs, torch.rand(50, 1) * 2 - 1, obs + 0.01 * torch.randn(50, 5))
    save_model(model, tmp_path / "model" / "model.pt", {"task": "cartpole-swingup", "data_dt": 0.01})
    return tmp_path / "model"


def _refused(capsys, argv) -> str:
    """Run ``argv``; it must exit with 2 and one line on stderr, which is returned."""
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(f"mbrl-gym {argv[0]}: error: "), err
    return err


@pytest.fixture
def no_cuda(monkeypatch):
    """This process's torch as a CPU-only build (whatever the machine has)."""
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    monkeypatch.setattr(torch.version, "cuda", None)


# -- a learned model on a task it cannot plan -------------------------------------------------------------


def test_a_model_on_a_task_without_a_batched_reward_is_refused_like_the_true_model(cartpole_model, tmp_path, capsys):
    out = tmp_path / "ev"
    learned = _refused(
        capsys, ["evaluate", "--task", "acrobot-swingup", "--model", str(cartpole_model), "--out", str(out), *FAST]
    )
    true = _refused(capsys, ["evaluate", "--task", "acrobot-swingup", "--out", str(out), *FAST])
    assert "acrobot-swingup has no batched reward, so it cannot be planned with" in learned
    assert "acrobot-swingup has no batched reward, so it cannot be planned with" in true
    assert not out.exists()


def test_a_model_on_a_task_of_other_sizes_is_refused_naming_both(cartpole_model, tmp_path, capsys):
    out = tmp_path / "ev"
    err = _refused(
        capsys, ["evaluate", "--task", "walker-walk", "--model", str(cartpole_model), "--out", str(out), *FAST]
    )
    assert "trained on cartpole-swingup (observation size 5, action size 1)" in err
    assert "walker-walk has observation size 24 and action size 6" in err
    assert not out.exists()


# -- numbers that are 0 are refused, not replaced by a default --------------------------------------------


@pytest.mark.parametrize(
    "flag, value, field",
    [
        ("--control-dt", "0", "EvaluationConfig.control_dt"),
        ("--n-particles", "0", "PlannerConfig.n_particles"),
        ("--n-iterations", "0", "PlannerConfig.n_iterations"),
        ("--episodes", "0", "EvaluationConfig.episodes"),
    ],
)
def test_evaluate_refuses_a_zero_before_creating_its_folder(flag, value, field, tmp_path, capsys):
    out = tmp_path / "ev"
    err = _refused(capsys, ["evaluate", "--task", "cartpole-swingup", flag, value, "--out", str(out), *FAST])
    assert field in err and "got 0" in err
    assert not out.exists()


def test_a_zero_control_step_reaches_the_learned_policy_as_a_zero(cartpole_model):
    from mbrl_gym.planning import learned_model_policy, planner_preset

    planner = planner_preset("cartpole-swingup").replace(replan_interval_s=None)
    assert learned_model_policy(cartpole_model, planner, control_dt=0.02).control_dt == 0.02
    assert learned_model_policy(cartpole_model, planner).control_dt == pytest.approx(0.01)  # the model's data step
    with pytest.raises((ValueError, ZeroDivisionError)):  # never silently the default
        learned_model_policy(cartpole_model, planner, control_dt=0.0)


# -- --out that cannot be a folder ---------------------------------------------------------------------------


@pytest.mark.parametrize("command", ["collect", "evaluate", "train-model", "demo", "experiment"])
def test_an_out_that_is_a_file_is_refused_and_left_alone(command, tmp_path, capsys):
    existing = tmp_path / "notes.txt"
    existing.write_text("mine")
    head = {
        "collect": ["collect", "--task", "cartpole-swingup"],
        "evaluate": ["evaluate", "--task", "cartpole-swingup"],
        "train-model": ["train-model", "--dataset", str(tmp_path)],
        "demo": ["demo", "--quick"],
        "experiment": ["experiment", "det-vs-sto", "--quick"],
    }[command]
    err = _refused(capsys, [*head, "--out", str(existing), *FAST])
    assert f"--out {str(existing)!r} is a file, not a folder" in err
    assert existing.read_text() == "mine" and sorted(p.name for p in tmp_path.iterdir()) == ["notes.txt"]
    err = _refused(capsys, [*head, "--out", str(existing / "run"), *FAST])
    assert f"{str(existing)!r} is a file" in err


def test_an_out_in_a_read_only_folder_is_refused(tmp_path, capsys, monkeypatch):
    locked = tmp_path / "locked"
    locked.mkdir()
    if os.geteuid() == 0:  # root may write anywhere: make this folder read-only as a user would see it
        access = os.access
        monkeypatch.setattr(os, "access", lambda path, mode, **kw: Path(path) != locked and access(path, mode, **kw))
    else:
        locked.chmod(0o555)
    try:
        err = _refused(capsys, ["collect", "--task", "cartpole-swingup", "--out", str(locked / "run"), *FAST])
        assert f"--out {str(locked / 'run')!r} is read-only for this user (its parent {str(locked)!r}" in err
        err = _refused(capsys, ["collect", "--task", "cartpole-swingup", "--out", str(locked), *FAST])
        assert f"--out {str(locked)!r} is read-only for this user; give a folder you may write to" in err
        assert list(locked.iterdir()) == []
    finally:
        locked.chmod(0o755)


def test_out_folder_helpers(tmp_path):
    assert check_out_dir(tmp_path / "a" / "b") == tmp_path / "a" / "b" and not (tmp_path / "a").exists()
    assert make_out_dir(tmp_path / "a" / "b").is_dir()
    (tmp_path / "f").write_text("")
    with pytest.raises(ValueError, match="output folder .* is a file, not a folder"):
        make_out_dir(tmp_path / "f")


# -- devices ----------------------------------------------------------------------------------------------


def test_device_names_resolve_or_are_refused_by_name(no_cuda, monkeypatch):
    assert resolve_device("auto") == resolve_device(None) == resolve_device(" CPU ") == torch.device("cpu")
    with pytest.raises(ValueError, match=r"--device must be 'auto', 'cpu', 'cuda' or 'cuda:N', got 'gpu'"):
        resolve_device("gpu", "--device")
    with pytest.raises(ValueError, match=r"^device must be .* got 1$"):
        resolve_device(1)
    with pytest.raises(ValueError, match=r"TrainingConfig.device='cuda': no CUDA device .* built without CUDA; use "):
        resolve_device("cuda", "TrainingConfig.device")
    monkeypatch.setattr(torch.version, "cuda", "12.4")
    with pytest.raises(ValueError, match="built with CUDA 12.4 but sees no GPU"):
        resolve_device("cuda:0")
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 1)
    assert resolve_device("auto") == torch.device("cuda") and resolve_device("cuda:0") == torch.device("cuda", 0)
    with pytest.raises(ValueError, match=r"'cuda:3': this machine has 1 CUDA device\(s\), cuda:0 to cuda:0"):
        resolve_device("cuda:3")


@pytest.mark.parametrize("command", ["train-model", "evaluate", "collect"])
def test_device_cuda_without_cuda_says_so_and_how_to_choose_cpu(command, no_cuda, cartpole_model, tmp_path, capsys):
    out = tmp_path / "run"
    head = {
        "train-model": ["train-model", "--dataset", str(tmp_path)],
        "evaluate": ["evaluate", "--task", "cartpole-swingup", "--model", str(cartpole_model)],
        "collect": ["collect", "--task", "cartpole-swingup"],
    }[command]
    err = _refused(capsys, [*head, "--device", "cuda", "--out", str(out), *FAST])
    assert "--device='cuda': no CUDA device is available" in err and err.rstrip().endswith("use --device cpu")
    assert not out.exists()


# -- arguments checked before anything is written --------------------------------------------------------


@pytest.mark.parametrize(
    "argv, message",
    [
        (["collect", "--task", "cartpole-swingup", "--timesteps", "5"], "shorter than one training episode"),
        (
            ["collect", "--task", "cartpole-swingup", "--episodes-per-snapshot", "1"],
            "episodes_per_snapshot must be >= 2",
        ),
        (["collect", "--task", "cartpole-swingup", "--hyperparams", "{"], "--hyperparams is not valid JSON"),
        (["collect", "--task", "cartpole-swingup", "--snapshot-steps", "10,x"], "--snapshot-steps takes timesteps"),
        (["collect", "--task", "cartpole-swingup", "--threads", "0"], "--threads must be a positive number"),
        (["train-model", "--dataset", "no/such/dataset"], "no/such/dataset"),
        (["evaluate", "--task", "cartpole-swingup", "--model", "no/such/model.pt"], "no such checkpoint"),
        (["demo", "--quick", "--seconds", "0"], "DemoConfig.episode_s"),
        (["demo", "--quick", "--task", "acrobot-swingup"], "acrobot-swingup has no batched reward"),
        (["experiment", "det-vs-sto", "--quick", "--workers", "0"], "--workers must be a positive number"),
        (["experiment", "det-vs-sto", "--quick", "--threads", "0"], "--threads must be a positive number"),
    ],
)
def test_a_refused_command_leaves_no_folder(argv, message, tmp_path, capsys):
    out = tmp_path / "run"
    threads = [] if "--threads" in argv else ["--threads", "1"]
    err = _refused(capsys, [*argv, "--out", str(out), "--no-progress", *threads])
    assert message in err
    assert not out.exists()


def test_one_episode_per_snapshot_is_refused_at_collection_with_the_reason():
    from mbrl_gym.data import CollectConfig

    with pytest.raises(ValueError, match=r"episodes_per_snapshot must be >= 2, got 1: .* split holds out episodes"):
        CollectConfig(task="cartpole-swingup", episodes_per_snapshot=1)
    assert CollectConfig(task="cartpole-swingup", episodes_per_snapshot=2).episodes_per_snapshot == 2


# -- threads ----------------------------------------------------------------------------------------------


COMPUTING = {
    "collect": ["collect", "--task", "cartpole-swingup"],
    "train-model": ["train-model", "--dataset", "somewhere"],
    "evaluate": ["evaluate", "--task", "cartpole-swingup"],
    "demo": ["demo", "--quick"],
    "experiment": ["experiment", "det-vs-sto", "--quick"],
}


class _Stop(Exception):
    pass


@pytest.mark.parametrize("command", sorted(COMPUTING))
def test_every_computing_command_configures_its_threads_before_any_work(command, tmp_path, monkeypatch):
    import mbrl_gym.common.threads as threads_module
    from mbrl_gym.demo import default_demo_threads

    calls = []

    def configure(n_threads=None):
        calls.append(n_threads)
        raise _Stop

    monkeypatch.setattr(threads_module, "configure_threads", configure)
    out = tmp_path / "run"
    with pytest.raises(_Stop):
        main([*COMPUTING[command], "--threads", "3", "--out", str(out), "--no-progress"])
    with pytest.raises(_Stop):
        main([*COMPUTING[command], "--out", str(out), "--no-progress"])
    # None: the thread policy; the demo, meant to run alone, takes its own default (2 where there are 2 cores).
    default = default_demo_threads() if command == "demo" else None
    assert calls == [3, default] and not out.exists()


def test_evaluate_threads_reach_the_simulator_and_default_to_the_policy(tmp_path, monkeypatch):
    import mbrl_gym.evaluation.runner as runner_module

    monkeypatch.setattr(runner_module, "default_threads", lambda: 3)  # the policy's count, whatever this machine has
    seen = []
    original = runner_module.true_model_policy

    def recording(env, config=None, seed=0, n_threads=2, **kwargs):
        seen.append(n_threads)
        return original(env, config, seed=seed, n_threads=n_threads, **kwargs)

    monkeypatch.setattr(runner_module, "true_model_policy", recording)
    args = ["evaluate", "--task", "cartpole-swingup", "--episodes", "1", "--time-limit-s", "0.02", "--n-particles", "4"]
    assert main([*args, "--out", str(tmp_path / "a"), "--no-progress", "--threads", "1"]) == 0
    assert torch.get_num_threads() == 1
    assert main([*args, "--out", str(tmp_path / "b"), "--no-progress"]) == 0
    assert seen == [1, 3]


def test_experiment_threads_go_to_each_worker(tmp_path, monkeypatch):
    import mbrl_gym.experiments as experiments
    from mbrl_gym.experiments.runner import RunnerSummary

    passed = {}

    def fake_run(config, out, **kwargs):
        passed.update(kwargs)
        return RunnerSummary(Path(out), 0, 0, 0, [], {})

    monkeypatch.setattr(experiments, "run_experiment", fake_run)
    monkeypatch.setattr(experiments, "write_report", lambda out: type("R", (), {"markdown": ""})())
    argv = ["experiment", "det-vs-sto", "--quick", "--workers", "2", "--threads", "1", "--out", str(tmp_path / "x")]
    assert main([*argv, "--no-progress"]) == 0
    assert passed["threads_per_worker"] == 1 and passed["workers"] == 2


def test_the_experiment_runner_refuses_bad_thread_counts(tmp_path):
    from mbrl_gym.experiments import get_experiment, run_experiment

    with pytest.raises(ValueError, match="threads_per_worker must be a positive integer"):
        run_experiment(get_experiment("det-vs-sto", quick=True), tmp_path / "x", threads_per_worker=0, log=None)
    assert not (tmp_path / "x").exists()


# -- a flag that only means something beside another ------------------------------------------------------


@pytest.mark.parametrize(
    "flags, named",
    [
        (["--value-updates", "50"], "add --terminal-value"),
        (["--optimism", "1"], "--optimism 1.0 and --optimism-rounds 0 go together"),
        (["--optimism-rounds", "2"], "--optimism 0.0 and --optimism-rounds 2 go together"),
    ],
)
def test_learn_refuses_a_flag_without_its_partner(flags, named, tmp_path, capsys):
    out = tmp_path / "run"
    err = _refused(
        capsys, ["learn", "--task", "cartpole-swingup", "--timesteps", "100", *flags, "--out", str(out), *FAST]
    )
    assert named in err
    assert not out.exists()
