"""The paper's studies as named experiments, each at a full size (close to the paper's) and a ``quick`` one.

The paper's figures are images; where its text does not give a figure's values (ensemble sizes, horizons,
noise levels, replan intervals, time steps) the values below are our reading of the figure's range, and
each builder's docstring says so. Table 1 supplies everything a variant does not override.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

from mbrl_gym.common.timesteps import multiple_of
from mbrl_gym.experiments.config import ExperimentConfig, Variant
from mbrl_gym.planning.config import TRUE_MODEL

# The four domains of the ablations (Sec. 4; the humanoid only enters Fig. 2, where every model fails on it).
PAPER_TASKS = ("cartpole-swingup", "finger-spin", "ball_in_cup-catch", "walker-walk")
WALKER_TASKS = ("walker-stand", "walker-walk", "walker-run")  # Table 2
KINDS = ("deterministic", "stochastic")
SHORT = {"deterministic": "det", "stochastic": "sto"}

# The control step datasets are collected at: the finest step every model time step of Table 1 (and of
# the time-step study) is a whole multiple of, and a multiple of the task's physics step.
DATA_CONTROL_DT = {
    "cartpole-swingup": 0.01,
    "finger-spin": 0.01,
    "ball_in_cup-catch": 0.01,
    "walker-stand": 0.005,
    "walker-walk": 0.005,
    "walker-run": 0.005,
    "humanoid-stand": 0.005,
}
# Full size: 5 snapshots x 100 episodes = the paper's 500 episodes (Sec. 4.1). The paper's agent is MPO;
# ours is SAC, trained for these many environment steps (our choice: enough to reach a good last snapshot).
FULL_TIMESTEPS = {
    "cartpole-swingup": 200_000,
    "finger-spin": 500_000,
    "ball_in_cup-catch": 200_000,
    "walker-stand": 1_000_000,
    "walker-walk": 1_000_000,
    "walker-run": 1_000_000,
    "humanoid-stand": 2_000_000,
}
FULL_SEEDS = (0, 1, 2, 3, 4)  # "averaged over five seeds" (every figure caption)
FULL_EPISODES = 5

# --quick: a tiny dataset (a few hundred SAC steps, 2 snapshots x 3 half-second episodes: long enough for the
# 21-observation windows of cartpole's H = 20 at 0.01 s), 20 updates of a small network, one 0.2 s evaluation
# episode planned with 8 particles. For smoke runs only: the numbers mean nothing.
QUICK_COLLECT: dict[str, Any] = {
    "total_timesteps": 200,
    "n_snapshots": 2,
    "episodes_per_snapshot": 3,
    "time_limit_s": 0.5,
    "hyperparams": {"learning_starts": 50, "batch_size": 16, "policy_kwargs": {"net_arch": [16, 16]}},
}
QUICK_MODEL: dict[str, Any] = {"hidden_sizes": (16, 16)}
QUICK_TRAINING: dict[str, Any] = {"n_updates": 20, "eval_every": 10, "batch_size": 16}
QUICK_PLANNER: dict[str, Any] = {"n_particles": 8}
QUICK_EPISODE_S = 0.2


def _sized(
    name: str,
    variants: Sequence[Variant],
    tasks: Sequence[str],
    quick: bool,
    description: str,
    paper_ref: str,
    x_label: str | None = None,
    x_log: bool = False,
) -> ExperimentConfig:
    control_dt = {t: DATA_CONTROL_DT.get(t) for t in set(tasks) | {v.train_task for v in variants if v.train_task}}
    if quick:
        return ExperimentConfig(
            name=name,
            tasks=tuple(tasks),
            variants=tuple(variants),
            seeds=(0,),
            episodes=1,
            time_limit_s=QUICK_EPISODE_S,
            collect={**QUICK_COLLECT, "control_dt": control_dt},
            model_overrides=dict(QUICK_MODEL),
            training_overrides=dict(QUICK_TRAINING),
            planner_overrides=dict(QUICK_PLANNER),
            description=description,
            paper_ref=paper_ref,
            x_label=x_label,
            x_log=x_log,
            quick=True,
        )
    timesteps = {t: FULL_TIMESTEPS.get(t, 500_000) for t in control_dt}
    return ExperimentConfig(
        name=name,
        tasks=tuple(tasks),
        variants=tuple(variants),
        seeds=FULL_SEEDS,
        episodes=FULL_EPISODES,
        collect={
            "n_snapshots": 5,
            "episodes_per_snapshot": 100,
            "control_dt": control_dt,
            "total_timesteps": timesteps,
        },
        default_dataset_dir="runs/collect/{task}-sac-seed0",
        description=description,
        paper_ref=paper_ref,
        x_label=x_label,
        x_log=x_log,
    )


def _true(**kw: Any) -> Variant:
    return Variant(label="true model", model=TRUE_MODEL, series="true model", **kw)


def det_vs_sto(quick: bool = False) -> ExperimentConfig:
    """Fig. 2 / Sec. 4.2: the Table 1 deterministic (multi-step loss) vs stochastic (1-step NLL) ensembles,
    with the true model as the baseline, on the four ablation domains and the humanoid."""
    variants = [Variant(label=SHORT[k], model=k) for k in KINDS] + [_true()]
    tasks = ("cartpole-swingup",) if quick else (*PAPER_TASKS, "humanoid-stand")
    return _sized(
        "det-vs-sto",
        variants,
        tasks,
        quick,
        "Deterministic vs stochastic ensembles with their Table 1 settings, against planning with the simulator.",
        "Fig. 2, Sec. 4.2",
    )


# Fig. 3: H of the multi-step loss. The text names 1 (the 1-step loss), 3-5 (best), 10 ("up to 10 steps is
# higher than 1-step") and "very long horizons"; Table 1's longest is 20.
HORIZONS = (1, 3, 5, 10, 20)


def multi_step(quick: bool = False) -> ExperimentConfig:
    """Fig. 3 / Sec. 4.3: the deterministic ensemble trained with multi-step horizons H in ``HORIZONS``
    (steps of the model's time step); stochastic models have no multi-step loss in the paper."""
    variants = [
        Variant(label=f"H={h}", model="deterministic", training_overrides={"multi_step_horizon": h}, series="det", x=h)
        for h in HORIZONS
    ]
    return _sized(
        "multi-step",
        variants,
        ("cartpole-swingup",) if quick else PAPER_TASKS,
        quick,
        "1-step vs multi-step loss for the deterministic ensemble: reward and 0.5 s trajectory MSE against H.",
        "Fig. 3, Sec. 4.3",
        x_label="multi-step horizon H [steps]",
        x_log=True,
    )


# Fig. 4: members of the ensemble. The text compares a single network with ensembles and finds the gain
# "beyond five ensemble components is marginal" (Table 1 uses 5).
ENSEMBLE_SIZES = (1, 3, 5, 10)


def ensemble_size(quick: bool = False) -> ExperimentConfig:
    """Fig. 4 / Sec. 4.4: ensembles of ``ENSEMBLE_SIZES`` members, deterministic and stochastic."""
    variants = [
        Variant(label=f"{SHORT[k]} E={n}", model=k, model_overrides={"n_members": n}, series=SHORT[k], x=n)
        for k in KINDS
        for n in ENSEMBLE_SIZES
    ]
    return _sized(
        "ensemble-size",
        variants,
        ("cartpole-swingup",) if quick else PAPER_TASKS,
        quick,
        "Single network vs ensembles: reward against the number of members, both model types.",
        "Fig. 4, Sec. 4.4",
        x_label="ensemble members",
        x_log=True,
    )


# Fig. 5: lambda of the input noise. Table 1's values span 0 to 5e-2; the text says too large an amplitude
# drops the reward, so the grid extends one step beyond (1e-1).
INPUT_NOISE = (0.0, 1e-3, 1e-2, 5e-2, 1e-1)


def input_noise(quick: bool = False) -> ExperimentConfig:
    """Fig. 5 / Sec. 4.5: input noise amplitudes ``INPUT_NOISE`` (lambda, in units of the data's Cholesky
    factor) for both model types."""
    variants = [
        Variant(
            label=f"{SHORT[k]} noise={lam:g}",
            model=k,
            training_overrides={"input_noise": lam},
            series=SHORT[k],
            x=lam,
        )
        for k in KINDS
        for lam in INPUT_NOISE
    ]
    return _sized(
        "input-noise",
        variants,
        ("cartpole-swingup",) if quick else PAPER_TASKS,
        quick,
        "Perfect observations vs input noise lambda * L_D * omega during training.",
        "Fig. 5, Sec. 4.5",
        x_label="input noise lambda",
    )


def dataset_quality(quick: bool = False) -> ExperimentConfig:
    """Fig. 7 / Sec. 7.1: a model per snapshot's episodes ("dataset 0" the earliest, near-random agent, the
    last the converged one), both model types, and the true model. The run JSONs carry the dataset's
    per-snapshot rollout scores, which the figure's "average dataset reward" compares against."""
    n_snapshots = QUICK_COLLECT["n_snapshots"] if quick else 5
    variants = [
        Variant(label=f"{SHORT[k]} dataset {s}", model=k, snapshots=(s,), series=SHORT[k], x=s)
        for k in KINDS
        for s in range(n_snapshots)
    ] + [_true()]
    return _sized(
        "dataset-quality",
        variants,
        ("cartpole-swingup",) if quick else PAPER_TASKS,
        quick,
        "Model generalisation w.r.t. the dataset: train on one snapshot's episodes only.",
        "Fig. 7, Sec. 7.1",
        x_label="dataset (snapshot)",
    )


def transfer_label(kind: str, train_task: str) -> str:
    """The task-transfer variant of a model ``kind`` trained on ``train_task``'s data, e.g.
    ``"det trained on walker-walk"``."""
    return f"{SHORT[kind]} trained on {train_task}"


def task_transfer(quick: bool = False) -> ExperimentConfig:
    """Table 2 / Sec. 7.2: models trained on walker stand, walk or run data, planned on each walker task
    (the run's task is the evaluation task, ``train_task`` the data's), both model types, and the true model."""
    train_tasks = ("walker-walk", "walker-run") if quick else WALKER_TASKS
    variants = [
        Variant(label=transfer_label(k, t), model=k, train_task=t, series=SHORT[k]) for t in train_tasks for k in KINDS
    ] + [_true()]
    return _sized(
        "task-transfer",
        variants,
        ("walker-walk", "walker-run") if quick else WALKER_TASKS,
        quick,
        "Model generalisation w.r.t. the task: train on one walker task's data, plan on another.",
        "Table 2, Sec. 7.2",
    )


# Fig. 8: seconds between replans. Table 1 replans every 1/100 s; the figure decreases the replan frequency.
# The text gives no values: 100, 50, 25 and 12.5 Hz here. The environment keeps Table 1's 0.01 s control
# step so every variant is scored on the same episodes.
REPLAN_INTERVALS_S = (0.01, 0.02, 0.04, 0.08)


def replan_interval(quick: bool = False) -> ExperimentConfig:
    """Fig. 8 / Sec. 7.3: replan intervals ``REPLAN_INTERVALS_S`` for the deterministic, stochastic and true
    models. One model per kind and seed serves every interval (the runner caches it by its config)."""
    variants = [
        Variant(
            label=f"{name} replan={dt:g}s",
            model=kind,
            planner_overrides={"replan_interval_s": dt},
            evaluation_overrides={"control_dt": 0.01},
            series=name,
            x=dt,
        )
        for kind, name in (("deterministic", "det"), ("stochastic", "sto"), (TRUE_MODEL, "true model"))
        for dt in REPLAN_INTERVALS_S
    ]
    return _sized(
        "replan-interval",
        variants,
        ("cartpole-swingup",) if quick else PAPER_TASKS,
        quick,
        "Reward as the replan frequency decreases, for learned and true models.",
        "Fig. 8, Sec. 7.3",
        x_label="replan interval [s]",
        x_log=True,
    )


# Fig. 9: the multi-step horizon grown linearly from 1 (Sec. 7.4), against the constant horizon of Fig. 3.
SCHEDULE_HORIZONS = (3, 5, 10, 20)


def multi_step_schedule(quick: bool = False) -> ExperimentConfig:
    """Fig. 9 / Sec. 7.4: deterministic ensembles with H in ``SCHEDULE_HORIZONS`` reached by a linear schedule
    over training, and the same H held constant."""
    variants = [
        Variant(
            label=f"{schedule} H={h}",
            model="deterministic",
            training_overrides={"multi_step_horizon": h, "horizon_schedule": schedule},
            series=schedule,
            x=h,
        )
        for schedule in ("linear", "constant")
        for h in SCHEDULE_HORIZONS
    ]
    return _sized(
        "multi-step-schedule",
        variants,
        ("cartpole-swingup",) if quick else PAPER_TASKS,
        quick,
        "Multi-step loss with a linear horizon schedule vs a constant horizon.",
        "Fig. 9, Sec. 7.4",
        x_label="final multi-step horizon H [steps]",
        x_log=True,
    )


# Figs. 10-11: the model's time step. The text names 1/100 s (fine; best for cartpole and finger), 1/40-1/100 s
# (lowest MSE), 1/20-1/25 s (ball in cup's best) and coarser than 1/10 s; finer than 1/100 s needs data at a
# finer step than cartpole's and finger's physics allow, so 1/200 s runs on the walker only.
MODEL_DTS_S = (0.005, 0.01, 0.02, 0.025, 0.04, 0.05, 0.1)


def _dt_fits(dt: float, data_dt: float) -> bool:
    return multiple_of(dt, data_dt) is not None


def time_step(quick: bool = False) -> ExperimentConfig:
    """Figs. 10-11 / Sec. 7.5: model time steps ``MODEL_DTS_S`` (seconds) for both model types; each step
    runs on the tasks whose dataset step it is a whole multiple of (``DATA_CONTROL_DT``)."""
    tasks = ("cartpole-swingup",) if quick else PAPER_TASKS
    dts = (0.01, 0.02) if quick else MODEL_DTS_S  # 0.5 s quick episodes: 25 steps at 0.02 s, enough for H = 20
    variants = []
    for kind in KINDS:
        for dt in dts:
            fits = tuple(t for t, data_dt in DATA_CONTROL_DT.items() if _dt_fits(dt, data_dt))
            if fits:
                variants.append(
                    Variant(
                        label=f"{SHORT[kind]} dt={dt:g}s",
                        model=kind,
                        model_overrides={"dt": dt},
                        tasks=fits,
                        series=SHORT[kind],
                        x=dt,
                    )
                )
    return _sized(
        "time-step",
        variants,
        tasks,
        quick,
        "The model's time step (a multiple of the data's): reward and trajectory MSE against dt.",
        "Figs. 10-11, Sec. 7.5",
        x_label="model time step [s]",
        x_log=True,
    )


EXPERIMENTS: dict[str, Callable[[bool], ExperimentConfig]] = {
    "det-vs-sto": det_vs_sto,
    "multi-step": multi_step,
    "ensemble-size": ensemble_size,
    "input-noise": input_noise,
    "dataset-quality": dataset_quality,
    "task-transfer": task_transfer,
    "replan-interval": replan_interval,
    "multi-step-schedule": multi_step_schedule,
    "time-step": time_step,
}


def experiment_names() -> list[str]:
    return list(EXPERIMENTS)


def get_experiment(
    name: str,
    quick: bool = False,
    tasks: Sequence[str] | None = None,
    seeds: Sequence[int] | None = None,
    datasets: dict[str, str] | None = None,
    episodes: int | None = None,
    time_limit_s: float | None = None,
    model_overrides: dict[str, Any] | None = None,
    training_overrides: dict[str, Any] | None = None,
    planner_overrides: dict[str, Any] | None = None,
) -> ExperimentConfig:
    """The named study at full or ``quick`` size, or at a size of your own between them.

    Args:
        name: one of ``experiment_names``.
        quick: the smoke-test size instead of the paper's.
        tasks: plan on these tasks instead of the study's (e.g. only ``["cartpole-swingup"]``).
        seeds: these seeds instead of the study's.
        datasets: task -> existing collection folder, over the study's datasets.
        episodes: evaluation episodes per run instead of the study's.
        time_limit_s: evaluation episode length in seconds instead of the study's (dm_control's full episode).
        model_overrides, training_overrides, planner_overrides: fields over the study's experiment-wide
            overrides (e.g. ``{"n_updates": 5000}``); a variant's own overrides still win, so a study keeps
            what it varies (the multi-step study's ``multi_step_horizon``).
    """
    builder = EXPERIMENTS.get(name)
    if builder is None:
        raise ValueError(f"unknown experiment {name!r}; experiments are {', '.join(EXPERIMENTS)}")
    config = builder(quick)
    changes: dict[str, Any] = {}
    if tasks:
        changes["tasks"] = tuple(tasks)
        collect = dict(config.collect)
        per_task: dict[str, dict[str, Any]] = {"control_dt": DATA_CONTROL_DT, "total_timesteps": FULL_TIMESTEPS}
        for field, table in per_task.items():
            if isinstance(collect.get(field), dict):
                collect[field] = {**{t: table[t] for t in tasks if t in table}, **collect[field]}
        changes["collect"] = collect
    if seeds:
        changes["seeds"] = tuple(int(s) for s in seeds)
    if datasets:
        changes["datasets"] = {**config.datasets, **datasets}
    if episodes is not None:
        changes["episodes"] = episodes
    if time_limit_s is not None:
        changes["time_limit_s"] = time_limit_s
    for field, overrides in (
        ("model_overrides", model_overrides),
        ("training_overrides", training_overrides),
        ("planner_overrides", planner_overrides),
    ):
        if overrides:
            changes[field] = {**getattr(config, field), **overrides}
    return config.replace(**changes) if changes else config
