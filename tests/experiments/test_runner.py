import json

import pytest

from mbrl_gym.common.stats import percentiles
from mbrl_gym.experiments import ExperimentConfig, Variant, get_experiment, run_experiment, write_report


def _results(out):
    return {p.stem: json.loads(p.read_text()) for p in (out / "runs").glob("*.json") if ".error" not in p.name}


def test_quick_run_writes_one_json_per_run(quick_results):
    config, out, summary = quick_results
    assert (summary.total, summary.done, summary.skipped, summary.failed) == (3, 3, 0, [])
    assert summary.stages == {"dataset": 1, "train": 2, "evaluate": 3}
    results = _results(out)
    assert set(results) == {f"cartpole-swingup__{v}__s0" for v in ("det", "sto", "true_model")}
    for record in results.values():
        assert record["status"] == "done" and record["config"]["evaluation"]["time_limit_s"] == 0.2
        assert record["config"]["planner"]["n_particles"] == 8
        assert len(record["metrics"]["episodes"]) == 1 and record["metrics"]["episodes"][0]["steps"] == 20
        assert {"mbrl-gym", "torch", "mujoco", "python"} <= set(record["versions"]) and record["machine"]["cores"] >= 1
        assert record["timings"]["evaluate_s"] > 0
    det = results["cartpole-swingup__det__s0"]
    assert det["config"]["train"]["training"]["n_updates"] == 20
    assert det["metrics"]["model"]["best"]["trajectory_mse"] > 0 and det["timings"]["train_s"] > 0
    assert len(det["metrics"]["dataset_snapshots"]) == 2
    assert results["cartpole-swingup__true_model__s0"]["metrics"]["model"] is None
    assert json.loads((out / "experiment.json").read_text())["experiment"] == config.to_dict()


def test_rerun_skips_finished_runs_and_resumes_a_lost_one(quick_results):
    config, out, _ = quick_results
    runs = sorted((out / "runs").glob("*.json"))
    mtimes = {p: p.stat().st_mtime_ns for p in runs}
    again = run_experiment(config, out, progress=False, log=None)
    assert (again.skipped, again.done, again.stages) == (3, 0, {})
    assert {p: p.stat().st_mtime_ns for p in runs} == mtimes
    # A run whose result was lost reruns; its model (cached by its config hash) is not retrained.
    lost = out / "runs" / "cartpole-swingup__det__s0.json"
    model = next((out / "cache" / "models").glob("cartpole-swingup-deterministic-*")) / "model.pt"
    model_mtime = model.stat().st_mtime_ns
    lost.unlink()
    resumed = run_experiment(config, out, progress=False, log=None)
    assert (resumed.skipped, resumed.done) == (2, 1) and lost.exists()
    assert model.stat().st_mtime_ns == model_mtime


def test_report_numbers_are_the_runs_scores(quick_results):
    _, out, _ = quick_results
    report = write_report(out)
    for name in ("report.md", "report.json", "figure.png", "figure_task.png"):
        assert (out / name).stat().st_size > 0, name
    for record in _results(out).values():
        cell = report.cells[record["variant"]]["cartpole-swingup"]
        expected = percentiles([e["score"] for e in record["metrics"]["episodes"]])
        assert cell["score"] == pytest.approx(expected)
        assert f"{expected['mean']:.1f} [{expected['p20']:.1f}, {expected['p80']:.1f}]" in report.markdown
    true_mean = report.cells["true model"]["cartpole-swingup"]["score"]["mean"]
    det = report.cells["det"]["cartpole-swingup"]
    assert det["ratio_to_true"] == pytest.approx(det["score"]["mean"] / true_mean)
    assert json.loads((out / "report.json").read_text())["cells"]["det"]["cartpole-swingup"]["runs"] == 1


def _pool_experiment(dataset) -> ExperimentConfig:
    quick = get_experiment("det-vs-sto", quick=True)
    return quick.replace(
        name="pool",
        datasets={"cartpole-swingup": str(dataset)},
        variants=(
            Variant(label="det E=1", model_overrides={"n_members": 1}),
            Variant(label="bad dt", model_overrides={"dt": 0.015}),  # not a multiple of the data's 0.01 s
        ),
    )


def test_process_pool_records_a_failure_without_stopping_the_grid(quick_dataset, tmp_path):
    out = tmp_path / "pool"
    summary = run_experiment(_pool_experiment(quick_dataset), out, workers=2, progress=False, log=None)
    assert summary.done == 1 and summary.failed == ["cartpole-swingup__bad_dt__s0"]
    error = json.loads((out / "runs" / "cartpole-swingup__bad_dt__s0.error.json").read_text())
    assert error["stage"] == "train" and "not a whole multiple" in error["error"]
    assert error["config"]["train"]["model"]["dt"] == 0.015
    report = write_report(out)
    assert "cartpole-swingup__bad_dt__s0" in report.failed and "## Failed runs" in report.markdown


def test_ray_backend(quick_dataset, tmp_path):
    pytest.importorskip("ray")
    quick = get_experiment("det-vs-sto", quick=True)
    config = quick.replace(name="ray", variants=(Variant(label="true", model="true"),))
    summary = run_experiment(
        config,
        tmp_path / "ray",
        backend="ray",
        progress=False,
        log=None,
        ray_init={"num_cpus": 1, "include_dashboard": False, "log_to_driver": False},
    )
    assert summary.done == 1 and not summary.failed
    assert _results(tmp_path / "ray")["cartpole-swingup__true__s0"]["metrics"]["score"]["mean"] >= 0


def test_bad_runner_arguments(quick_results):
    config, out, _ = quick_results
    with pytest.raises(ValueError, match="backend"):
        run_experiment(config, out, backend="slurm")
    with pytest.raises(ValueError, match="workers"):
        run_experiment(config, out, workers=0)
