"""The report's tables from hand-written run records (no training): the paper's Table 2 beside ours."""

import dataclasses
import json

from mbrl_gym.common.stats import percentiles
from mbrl_gym.experiments import build_report, get_experiment
from mbrl_gym.experiments.paper import TABLE_2


def _write_run(root, run_id, variant, task, model, task_scores, reward_discrepancy=None):
    record = {
        "run_id": run_id,
        "status": "done",
        "variant": variant,
        "task": task,
        "model": model,
        "series": variant,
        "x": None,
        "metrics": {"episodes": [{"score": s, "task_score": s} for s in task_scores], "model": None},
    }
    if reward_discrepancy is not None:
        record["metrics"]["reward_discrepancy_mean"] = reward_discrepancy
    (root / "runs" / f"{run_id}.json").write_text(json.dumps(record))


def test_task_transfer_report_prints_the_papers_table_2_beside_ours(tmp_path):
    config = get_experiment("task-transfer")
    (tmp_path / "runs").mkdir()
    (tmp_path / "experiment.json").write_text(json.dumps({"experiment": config.to_dict()}))
    det_walk = [810.0, 850.0, 900.0]
    _write_run(tmp_path, "walk__det", "det trained on walker-walk", "walker-walk", "deterministic", det_walk)
    _write_run(tmp_path, "walk__true", "true model", "walker-walk", "true", [990.0, 992.0])

    report = build_report(tmp_path)

    assert report.paper["table"] == "Table 2"
    assert report.paper["cells"]["true model"]["walker-run"] == {"p20": 563.1, "mean": 590.4, "p80": 634.0}
    ours = percentiles(det_walk)
    lines = report.markdown.splitlines()
    start = lines.index("## Beside the paper (Table 2): dm_control reward, ours / the paper's")
    rows = {line.split(" | ")[0].lstrip("| "): line for line in lines[start + 4 : start + 12] if line.startswith("|")}
    assert set(rows) == set(TABLE_2)  # every arm of the paper's table, run or not
    det_row = rows["det trained on walker-walk"]
    assert f"{ours['mean']:.1f} [{ours['p20']:.1f}, {ours['p80']:.1f}] / 869.0 [822.9, 962.3]" in det_row
    assert "- / 503.6 [463.5, 563.6]" in det_row  # walker-run: not run here, the paper's number alone
    assert "- / 394.6 [344.4, 446.2]" in rows["det trained on walker-stand"]


def test_reports_of_studies_the_paper_gives_no_numbers_for_have_no_paper_section(quick_results):
    from mbrl_gym.experiments import write_report

    _, out, _ = quick_results
    report = write_report(out)
    assert report.paper == {} and "Beside the paper" not in report.markdown


def test_the_reward_discrepancy_table_pools_each_runs_mean_over_seeds(tmp_path):
    (tmp_path / "runs").mkdir()
    study = dataclasses.replace(get_experiment("multi-step"), tasks=("ball_in_cup-catch",))
    (tmp_path / "experiment.json").write_text(json.dumps({"experiment": study.to_dict()}))
    _write_run(tmp_path, "h3__s0", "H=3", "ball_in_cup-catch", "deterministic", [995.0], reward_discrepancy=0.01)
    _write_run(tmp_path, "h3__s1", "H=3", "ball_in_cup-catch", "deterministic", [0.0], reward_discrepancy=0.03)
    _write_run(tmp_path, "h1__s0", "H=1", "ball_in_cup-catch", "deterministic", [500.0])  # an older record

    report = build_report(tmp_path)

    assert report.cells["H=3"]["ball_in_cup-catch"]["reward_discrepancy"] == percentiles([0.01, 0.03])
    assert report.cells["H=1"]["ball_in_cup-catch"]["reward_discrepancy"] is None
    lines = report.markdown.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith("## Reward discrepancy"))
    table = lines[start + 4 : start + 8]
    assert "| H=3 | +0.0200 [+0.0140, +0.0260] |" in table and "| H=1 | - |" in table
