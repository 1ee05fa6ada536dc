"""One quick det-vs-sto run on cartpole-swingup, shared by the runner and report tests (it collects its own tiny
dataset: 200 SAC steps, 2 snapshots x 3 half-second episodes; 20 updates; one 0.2 s episode with 8 particles)."""

import pytest

from mbrl_gym.experiments import get_experiment, run_experiment


@pytest.fixture(scope="session")
def quick_results(tmp_path_factory):
    """(config, results folder, RunnerSummary) of ``det-vs-sto --quick``."""
    out = tmp_path_factory.mktemp("experiment") / "det-vs-sto"
    config = get_experiment("det-vs-sto", quick=True)
    summary = run_experiment(config, out, progress=False, log=None)
    return config, out, summary


@pytest.fixture(scope="session")
def quick_dataset(quick_results):
    """The folder of the dataset the quick run collected (for tests that reuse it)."""
    _, out, _ = quick_results
    (path,) = [p for p in (out / "cache" / "datasets").iterdir() if p.is_dir()]
    return path
