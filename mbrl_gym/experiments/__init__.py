"""The paper's studies as named experiments, a runner over a process pool or Ray, and their report.

- ``get_experiment`` / ``EXPERIMENTS``: the studies (``det-vs-sto``, ``multi-step``, ...) as
  ``ExperimentConfig`` (variants of ``Variant`` over tasks and seeds), full or ``quick`` size.
- ``expand``: an experiment -> runs (task x variant x seed) and the datasets and models they share.
- ``run_experiment``: run (or resume) them; one JSON per run in ``<out>/runs``.
- ``write_report``: tables (markdown) and figures of a results folder.

This package sits on top of everything else; nothing below imports it.
"""

from mbrl_gym.experiments.config import ExperimentConfig, Variant
from mbrl_gym.experiments.plan import Plan, RunSpec, expand
from mbrl_gym.experiments.registry import EXPERIMENTS, experiment_names, get_experiment
from mbrl_gym.experiments.report import Report, build_report, write_report
from mbrl_gym.experiments.runner import RunnerSummary, run_experiment

__all__ = [
    "EXPERIMENTS",
    "ExperimentConfig",
    "Plan",
    "Report",
    "RunSpec",
    "RunnerSummary",
    "Variant",
    "build_report",
    "expand",
    "experiment_names",
    "get_experiment",
    "run_experiment",
    "write_report",
]
