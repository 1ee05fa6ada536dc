"""The ``mbrl-gym`` command line: thin subcommands over the library."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from typing import Any

LR_WARMUP_HELP = (
    "updates over which the learning rate ramps linearly up to its full value (default 0: full from the first)"
)
WEIGHT_AVERAGING_HELP = (
    "validate and keep a moving average of the weights with this decay per update (default 0: the weights "
    "themselves; 0.99 averages about the last 100 updates)"
)
CLIP_LIMITS_HELP = "the model clips predicted limited-joint positions to their range (cartpole's cart, reacher's wrist)"
UNIT_PAIRS_HELP = (
    "the model keeps predicted (cos, sin) pairs on the unit circle (cartpole's pole, walker's orientations)"
)
ELITE_MEAN_HELP = "execute the mean of the best 10%% of sequences, not the best one (the paper's argmax)"
THREADS_HELP = "the cores this job may use (torch, OpenMP and MuJoCo threads); default: the thread policy"


def _threads(args: argparse.Namespace) -> int:
    """Apply ``--threads`` to this process (torch, OpenMP/BLAS) before anything starts its thread pools."""
    from mbrl_gym.common.threads import configure_threads

    if args.threads is not None and args.threads < 1:
        raise ValueError(f"--threads must be a positive number of threads, got {args.threads}")
    return configure_threads(args.threads)


def _check_device(device: str | None) -> None:
    """``--device`` names a device this machine has (a clear error now rather than inside torch later)."""
    if device is not None:
        from mbrl_gym.common.device import resolve_device

        resolve_device(device, "--device")


def _check_out(out: str) -> str:
    """``--out`` can be written (checked before any work starts; nothing is created here)."""
    from mbrl_gym.common.io import check_out_dir

    check_out_dir(out, "--out")
    return out


def _cmd_envs(args: argparse.Namespace) -> int:
    from dm_control import suite

    from mbrl_gym.envs.task_spec import env_id, get_task_spec

    rows: list[dict[str, Any]] = []
    for domain, task in suite.ALL_TASKS:
        if args.domain and domain != args.domain:
            continue
        spec = get_task_spec(f"{domain}-{task}")
        reward = "none" if spec.reward is None else spec.reward.kind
        rows.append(
            {
                "id": env_id(domain, task),
                "obs": spec.obs_dim,
                "act": spec.action_dim,
                "control_dt": spec.default_control_dt,
                "physics_dt": spec.physics_dt,
                "steps": spec.episode_steps(),
                "batched_reward": reward,
                "reward_options": {} if spec.reward is None else dict(spec.reward.option_help),
            }
        )
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    header = f"{'id':40s} {'obs':>4s} {'act':>4s} {'control_dt':>10s} {'steps':>6s}  batched_reward"
    print(header)
    print("-" * len(header))
    for r in rows:
        steps = "inf" if r["steps"] is None else str(r["steps"])
        print(f"{r['id']:40s} {r['obs']:4d} {r['act']:4d} {r['control_dt']:10g} {steps:>6s}  {r['batched_reward']}")
    print(
        f"\n{len(rows)} tasks; batched_reward: exact = dm_control's reward, surrogate = smooth stand-in for a"
        " sparse one, approx = stand-in for an unobserved quantity, none = dm_control's reward only"
    )
    for r in rows:
        for name, meaning in r["reward_options"].items():
            print(f"{r['id']}: reward option {name} (--reward-option {name}=NUMBER): {meaning}")
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    from mbrl_gym.demo import DemoConfig, default_demo_threads, run_demo
    from mbrl_gym.envs.task_spec import get_task_spec

    config = (
        DemoConfig.quick(task=args.task, seed=args.seed) if args.quick else DemoConfig(task=args.task, seed=args.seed)
    )
    if args.seconds is not None:
        config = config.replace(episode_s=args.seconds)
    spec = get_task_spec(config.task)
    if not spec.has_batched_reward:  # found now, not after collecting and training for minutes
        raise ValueError(
            f"{spec.name} has no batched reward, so it cannot be planned with; `mbrl-gym envs` lists each task's "
            "batched_reward"
        )
    out = _check_out(args.out or f"runs/demo/{args.task}{'-quick' if args.quick else ''}")
    if args.threads is None:
        args.threads = default_demo_threads()
    _threads(args)
    run_demo(config, out, progress=not args.no_progress)
    return 0


def _model_label(model: str) -> str:
    """``true``, or the run folder's name of a learned model (``runs/models/det-H20/model.pt`` -> ``det-H20``)."""
    from mbrl_gym.models.checkpoint import checkpoint_path
    from mbrl_gym.planning.config import TRUE_MODEL

    if model == TRUE_MODEL:
        return model

    path = checkpoint_path(model)
    return (path.parent.name if path.name == "model.pt" else path.stem) or "model"


# PlannerConfig fields that a command's flag of the same name overrides (``_PLANNER_ARGUMENTS`` defines the flags).
_PLANNER_FLAGS = ("n_particles", "n_iterations", "horizon_s", "noise_std", "precision", "uncertainty_penalty")


def _planner_overrides(args: argparse.Namespace) -> dict[str, Any]:
    """The planner fields set on the command line, for ``planner_preset``; a command without a flag leaves it."""
    # "is not None": a 0 must reach the config's check, not silently mean "the preset's".
    overrides = {name: getattr(args, name) for name in _PLANNER_FLAGS if getattr(args, name, None) is not None}
    if getattr(args, "elite_mean", False):
        overrides["argmax"] = False
    if getattr(args, "reward_option", None):
        overrides["reward_options"] = dict(args.reward_option)
    return overrides


def _reward_option(text: str) -> tuple[str, float]:
    """``--reward-option``'s type: ``parse_reward_option``, its error in argparse's form."""
    from mbrl_gym.envs.rewards import parse_reward_option

    try:
        return parse_reward_option(text)
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from None


REWARD_OPTION_HELP = "NAME=NUMBER: an option of the task's reward the planner maximises (repeatable)"

# The planner's flags, defined once for every command that plans; ``_planner_overrides`` reads them back.
_PLANNER_ARGUMENTS: dict[str, dict[str, Any]] = {
    "--n-particles": {"type": int, "help": "override the preset's particles (candidates per replan)"},
    "--n-iterations": {"type": int, "help": "override the preset's CEM iterations (per replan)"},
    "--horizon-s": {"type": float, "help": "planning horizon in s (default: Table 1's)"},
    "--noise-std": {"type": float, "help": "override the preset's exploration noise (x action half-range)"},
    "--elite-mean": {"action": "store_true", "help": ELITE_MEAN_HELP},
    "--precision": {"choices": ["fp32", "bf16"], "help": "learned model's dtype in rollouts (default fp32)"},
    "--uncertainty-penalty": {
        "type": float,
        "help": "lambda: members' mean return - lambda x their spread (> 0 pessimistic, < 0 optimistic)",
    },
    "--reward-option": {
        "type": _reward_option,
        "action": "append",
        "metavar": "NAME=NUMBER",
        "help": REWARD_OPTION_HELP,
    },
}


def _add_planner_flags(parser: argparse.ArgumentParser, *flags: str) -> None:
    """Add the named planner flags (keys of ``_PLANNER_ARGUMENTS``) to a command's parser."""
    for flag in flags:
        parser.add_argument(flag, **_PLANNER_ARGUMENTS[flag])


def _cmd_evaluate(args: argparse.Namespace) -> int:
    from mbrl_gym.evaluation import EvaluationConfig, evaluate
    from mbrl_gym.planning import TRUE_MODEL, planner_preset

    planner = planner_preset(args.task, **_planner_overrides(args))
    config = EvaluationConfig(
        task=args.task,
        model=TRUE_MODEL if args.model is None else args.model,
        episodes=args.episodes,
        seed=args.seed,
        control_dt=args.control_dt,
        time_limit_s=args.time_limit_s,
        n_threads=args.threads,
        device=args.device,
        project_unit_pairs=args.unit_pairs,
        workers=args.workers,
    )
    if config.model != TRUE_MODEL:
        _check_device(config.device)
    out = _check_out(args.out or f"runs/evaluate/{args.task}-{_model_label(config.model)}-seed{args.seed}")
    _threads(args)
    summary = evaluate(config, planner, out_dir=out, progress=not args.no_progress)
    score, task_score = summary["score"], summary["task_score"]
    print(
        f"{summary['task']} ({summary['model']} model), {summary['episodes']} episodes: "
        f"score {score['mean']:.1f} [p20 {score['p20']:.1f}, p80 {score['p80']:.1f}], "
        f"dm_control reward {task_score['mean']:.1f} [p20 {task_score['p20']:.1f}, p80 {task_score['p80']:.1f}], "
        f"replan {1000 * summary['replan_time_s_median']:.0f} ms (median)"
    )
    print(f"results in {out}")
    return 0


def _cmd_collect(args: argparse.Namespace) -> int:
    from mbrl_gym.data import CollectConfig, collect

    try:
        hyperparams = json.loads(args.hyperparams) if args.hyperparams else {}
    except json.JSONDecodeError as error:
        raise ValueError(f"--hyperparams is not valid JSON: {error}") from None
    try:
        steps = [int(s) for s in args.snapshot_steps.split(",")] if args.snapshot_steps else None
    except ValueError:
        raise ValueError(f"--snapshot-steps takes timesteps separated by commas, got {args.snapshot_steps!r}") from None
    config = CollectConfig(
        task=args.task,
        algo=args.algo,
        total_timesteps=steps[-1] if steps else args.timesteps,
        n_snapshots=len(steps) if steps else args.snapshots,
        episodes_per_snapshot=args.episodes_per_snapshot,
        first_snapshot=args.first_snapshot,
        snapshot_steps=tuple(steps) if steps else None,
        seed=args.seed,
        control_dt=args.control_dt,
        time_limit_s=args.time_limit_s,
        reward=args.reward,
        n_envs=args.n_envs,
        action_repeat=args.action_repeat,
        hyperparams=hyperparams,
        deterministic_rollouts=args.deterministic,
        rollout_noise_std=args.rollout_noise_std,
        rollout_noise_correlation_s=args.rollout_noise_correlation_s,
        dataset_id=args.dataset_id,
        log_transitions=args.log_transitions,
        device=args.device,
    )
    _check_device(config.device)
    out = _check_out(args.out or f"runs/collect/{config.task}-{config.algo}-seed{config.seed}")
    _threads(args)
    result = collect(config, out, progress=not args.no_progress, snapshots_from=args.snapshots_from)
    print(f"load it with mbrl_gym.data.load_episodes({str(result.out_dir)!r})")
    print(f"or by id {result.dataset_id!r} with MINARI_DATASETS_PATH={result.out_dir / 'minari'}")
    return 0


def _cmd_train_model(args: argparse.Namespace) -> int:
    from mbrl_gym.models.fit import train_from_dataset

    model_overrides = {k: v for k, v in {"n_members": args.members, "dt": args.dt}.items() if v is not None}
    if args.hidden:
        model_overrides["hidden_sizes"] = tuple(args.hidden)
    training_overrides = {
        k: v
        for k, v in {
            "multi_step_horizon": args.horizon,
            "n_updates": args.updates,
            "eval_every": args.eval_every,
            "input_noise": args.input_noise,
            "horizon_schedule": args.schedule,
            "seed": args.seed,
            "device": args.device,
            "precision": args.precision,
            "fused_update": True if args.fused_update else None,
            "warmup_updates": args.lr_warmup,
            "weight_averaging": args.weight_averaging,
        }.items()
        if v is not None
    }
    _check_device(args.device)
    if args.added_share is not None and not args.add_episodes:
        raise ValueError("--added-share is the share of each batch from --add-episodes: give the evaluation folders")
    out = _check_out(args.out or f"runs/models/{args.kind}")
    added = None
    if args.add_episodes:
        from mbrl_gym.evaluation.runner import evaluation_episodes

        added = evaluation_episodes(*args.add_episodes)
    _threads(args)
    result = train_from_dataset(
        args.dataset,
        kind=args.kind,
        out_dir=out,
        snapshots=args.snapshots,
        model_overrides=model_overrides,
        training_overrides=training_overrides,
        progress=not args.no_progress,
        clip_position_limits=args.clip_limits,
        project_unit_pairs=args.unit_pairs,
        added=added,
        added_share=args.added_share,
    )
    best = result.best
    print(
        f"best at update {result.best_update}: test 1-step MSE {best['one_step_mse']:.3g}, "
        f"{best['trajectory_steps']}-step trajectory MSE {best['trajectory_mse']:.3g} (normalised, ensemble mean)"
    )
    print(f"model in {out}/model.pt ({result.samples_per_s:.0f} samples/s)")
    return 0


def _cmd_experiment(args: argparse.Namespace) -> int:
    from mbrl_gym.experiments import EXPERIMENTS, get_experiment, run_experiment, write_report

    if args.list or not args.name:
        for name, builder in EXPERIMENTS.items():
            config = builder(False)
            print(f"{name:22s} {config.paper_ref:22s} {len(config.variants):3d} variants  {config.description}")
        return 0 if args.list else 2
    datasets = {}
    for item in args.dataset or []:
        task, sep, path = item.partition("=")
        if not sep or not task or not path:
            raise ValueError(f"--dataset takes TASK=PATH, got {item!r}")
        datasets[task] = path
    training_overrides = {
        k: v for k, v in {"n_updates": args.updates, "eval_every": args.eval_every}.items() if v is not None
    }
    config = get_experiment(
        args.name,
        quick=args.quick,
        tasks=args.tasks,
        seeds=args.seeds,
        datasets=datasets,
        episodes=args.episodes,
        time_limit_s=args.time_limit_s,
        model_overrides={"hidden_sizes": tuple(args.hidden)} if args.hidden else None,
        training_overrides=training_overrides,
    )
    if args.workers < 1:
        raise ValueError(f"--workers must be a positive number of processes, got {args.workers}")
    out = _check_out(args.out or f"runs/experiments/{args.name}" + ("-quick" if args.quick else ""))
    _threads(args)
    summary = run_experiment(
        config,
        out,
        backend=args.backend,
        workers=args.workers,
        address=args.address,
        threads_per_worker=args.threads,
        progress=not args.no_progress,
    )
    print(
        f"{config.name}: {summary.done} runs finished, {summary.skipped} already done, {len(summary.failed)} failed"
        f" (of {summary.total}); results in {summary.out_dir}"
    )
    report = write_report(summary.out_dir)
    print(report.markdown)
    return 1 if summary.failed else 0


# `learn --terminal-value`: V's updates per round when --value-updates is not given.
VALUE_UPDATES_PER_ROUND = 2000


def _cmd_learn(args: argparse.Namespace) -> int:
    from mbrl_gym.agents import AgentConfig, MPCAgent

    fields = {
        "initial_episodes": args.initial_episodes,
        "initial_noise_beta": args.initial_noise_beta,
        "episodes_per_round": args.episodes_per_round,
        "updates_per_round": args.updates_per_round,
        "validation_every": args.validation_every,
        "own_data_fraction": args.own_data_fraction,
        "control_dt": args.control_dt,
        "time_limit_s": args.time_limit_s,
    }
    config = AgentConfig(task=args.task, seed=args.seed, **{k: v for k, v in fields.items() if v is not None})
    if args.warm_start:
        config = config.replace(warm_start=True)
    if args.clip_limits:
        config = config.replace(clip_position_limits=True)
    if args.unit_pairs:
        config = config.replace(project_unit_pairs=True)
    planner_overrides = _planner_overrides(args)
    if planner_overrides:
        from mbrl_gym.planning.config import planner_preset

        config = config.replace(planner=planner_preset(args.task, **planner_overrides))
    if args.value_updates is not None and not args.terminal_value:
        raise ValueError(
            f"--value-updates {args.value_updates} sets V's updates; add --terminal-value to fit a V at all"
        )
    if args.terminal_value:
        from mbrl_gym.agents import ValueConfig

        value_updates = VALUE_UPDATES_PER_ROUND if args.value_updates is None else args.value_updates
        config = config.replace(value=ValueConfig(n_updates=value_updates))
    if bool(args.optimism) != bool(args.optimism_rounds):
        raise ValueError(
            f"--optimism {args.optimism} and --optimism-rounds {args.optimism_rounds} go together: the first sets the "
            "optimistic lambda, the second how many MPC rounds use it; give both or neither"
        )
    if args.optimism_rounds:
        config = config.replace(uncertainty_penalty_by_round=(-abs(args.optimism),) * args.optimism_rounds)
    training_fields: dict[str, Any] = {}
    if args.multi_step_horizon is not None:
        training_fields["multi_step_horizon"] = args.multi_step_horizon
    if args.keep == "last":
        training_fields.update(keep="last", patience=None)
    if args.lr_warmup is not None:
        training_fields["warmup_updates"] = args.lr_warmup
    if args.weight_averaging is not None:
        training_fields["weight_averaging"] = args.weight_averaging
    if training_fields:
        training = config.resolved().training
        assert training is not None
        config = config.replace(training=training.replace(**training_fields))
    if args.step_s is not None:
        if args.control_dt is not None and args.control_dt != args.step_s:
            raise ValueError(
                f"--step-s {args.step_s} sets the control step too; drop --control-dt {args.control_dt} or make "
                "them equal"
            )
        config = config.with_time_step(args.step_s)
    _check_device(args.device)
    out = _check_out(args.out or f"runs/learn/{args.task}-seed{args.seed}")
    _threads(args)
    agent = MPCAgent(
        args.task,
        config,
        out_dir=out,
        init_dataset=args.init_dataset,
        init_model=args.init_model,
        device=args.device,
        verbose=0,
    )
    agent.learn(args.timesteps, progress_bar=not args.no_progress)
    print(f"{agent.spec.name}: score of each episode (dm_control reward, max 1000) after its environment steps")
    steps = 0
    for episode in agent.own_episodes():
        steps += len(episode)
        kind = "random" if episode.metadata["round"] == 0 else f"MPC, model of round {episode.metadata['round'] - 1}"
        print(f"  {steps:7d} steps  {episode.metadata.get('task_score', float('nan')):7.1f}   ({kind})")
    print(f"agent, data, models, scores.png and TensorBoard logs in {out}")
    return 0


def _cmd_distill(args: argparse.Namespace) -> int:
    import gymnasium as gym

    from mbrl_gym.agents import MPCAgent
    from mbrl_gym.agents.distill import DistillConfig, distill

    fields = {
        "iterations": args.iterations,
        "bc_episodes": args.bc_episodes,
        "episodes_per_iteration": args.episodes_per_iteration,
        "eval_episodes": args.eval_episodes,
        "teacher_noise": args.teacher_noise,
        "clean_bc_episodes": args.clean_bc_episodes,
    }
    config = DistillConfig(seed=args.seed, **{k: v for k, v in fields.items() if v is not None})
    out = _check_out(args.out)
    _threads(args)
    agent = MPCAgent.load(args.agent, verbose=0)
    assert agent.policy is not None  # a loaded agent has its model
    kwargs: dict[str, Any] = {"control_timestep": agent.control_dt}
    if agent.config.time_limit_s is not None:
        kwargs["time_limit_s"] = agent.config.time_limit_s
    env = gym.make(agent.spec.env_id, **kwargs)
    try:
        result = distill(agent.policy, env, config, out_dir=out, progress=not args.no_progress)
    finally:
        env.close()
    summary = result.summary
    scores = ", ".join(f"{s:.1f}" for s in summary["student_score"])
    print(f"{agent.spec.name}: the student's score after each fit: {scores}")
    if "teacher_score" in summary:
        print(f"the teacher (the agent's MPC) scored {summary['teacher_score']:.1f}")
    if "predict_timings" in summary:
        print(f"predict: {summary['predict_timings']['speedup']:.0f}x faster than the planner's")
    print(f"student (stable_baselines3.TD3.load) in {result.path}; records in {out}")
    return 0


def _cmd_report(args: argparse.Namespace) -> int:
    from mbrl_gym.experiments import write_report

    report = write_report(args.results_dir)
    print(report.markdown)
    print(f"written to {args.results_dir}/report.md, report.json and figure*.png")
    return 0


def _cmd_rank_plans(args: argparse.Namespace) -> int:
    from mbrl_gym.common.io import atomic_write_text
    from mbrl_gym.data import load_episodes
    from mbrl_gym.evaluation.ranking import planner_episodes, rank_plans
    from mbrl_gym.planning import LearnedDynamics, planner_preset

    _check_device(args.device)
    _threads(args)
    overrides = _planner_overrides(args)
    dynamics = LearnedDynamics.from_checkpoint(
        args.model,
        task=args.task,
        device=args.device,
        project_unit_pairs=args.unit_pairs,
        reward_options=overrides.get("reward_options"),
    )
    assert dynamics.task is not None  # from_checkpoint names the task or refuses
    config = planner_preset(dynamics.task, **overrides)
    dynamics.precision = config.precision
    if args.states_from == "dataset":
        if args.dataset is None:
            raise ValueError("--dataset is needed to rank at a dataset's states (or --states-from model / true)")
        data = load_episodes(args.dataset)
        if args.snapshots:
            data = data.filter(snapshots=args.snapshots)
        if args.split != "all":
            train, test = data.split()
            data = test if args.split == "test" else train
        where = f"{args.split} states"
    else:
        data = planner_episodes(
            dynamics if args.states_from == "model" else None,
            config,
            task=dynamics.task,
            episodes=args.episodes,
            time_limit_s=args.time_limit_s,
            seed=args.seed,
            n_threads=args.threads,
        )
        scores = ", ".join(f"{ep.metadata.get('task_score', float('nan')):.1f}" for ep in data)
        planned = "learned" if args.states_from == "model" else "true"
        where = (
            f"states of {args.episodes} x {args.time_limit_s:g} s planned with the {planned} model (scores {scores})"
        )
    report = rank_plans(
        dynamics, data, config, n_states=args.states, seed=args.seed, n_threads=args.threads, around=args.around
    )
    s = report.summary
    print(
        f"{dynamics.task}, {s['n_states']} {where}, {config.n_particles} candidates each: "
        f"rank correlation {s['spearman']['median']:.3f} [p20 {s['spearman']['p20']:.3f}, p80 "
        f"{s['spearman']['p80']:.3f}], regret {s['regret']['median']:.3f} (median; 0: the best candidate, 1: a "
        f"random one)"
    )
    print(
        f"reward per step of the model's pick {s['true_picked']['mean']:.3f} (it promised "
        f"{s['predicted_picked']['mean']:.3f}); best candidate {s['true_best']['mean']:.3f}, all candidates "
        f"{s['true_mean']['mean']:.3f}, the plan they were drawn around ({args.around}) {s['true_centre']['mean']:.3f} "
        "(means over states)"
    )
    print(
        f"the model's error on the candidates: normalised MSE {s['candidate_mse']['median']:.3f} over the horizon, "
        f"{s['candidate_mse_last']['median']:.3f} at its end (median over states)"
    )
    if args.out:
        states: dict[str, Any] = {"states_from": args.states_from, "around": args.around}
        if args.states_from == "dataset":
            states.update(dataset=args.dataset, split=args.split, snapshots=args.snapshots)
        else:
            states.update(episodes=args.episodes, time_limit_s=args.time_limit_s)
        record = {
            "model": args.model,
            **states,
            "planner": config.to_dict(),
            **report.to_dict(),
        }
        atomic_write_text(args.out, json.dumps(record, indent=2) + "\n")
        print(f"per-state results in {args.out}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="mbrl-gym", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("envs", help="list the registered tasks with their sizes and timing")
    p.add_argument("--domain", help="only this dm_control domain")
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    p.set_defaults(func=_cmd_envs)

    p = sub.add_parser("evaluate", help="plan on a task for some episodes and report normalised scores")
    p.add_argument("--task", required=True, help="e.g. cartpole-swingup")
    # No default here: the parser stays free of torch's import; the command reads None as the true model.
    p.add_argument("--model", help="'true' (the default) plans with the simulator; else a model.pt or its run folder")
    p.add_argument("--device", default="cpu", help="torch device of a learned model: cpu, cuda, cuda:N or auto")
    p.add_argument("--episodes", type=int, default=3)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", help="run folder (default runs/evaluate/<task>-<model>-seed<seed>); reruns resume")
    p.add_argument("--control-dt", type=float, help="env control step in s (default: Table 1 replan interval)")
    p.add_argument("--time-limit-s", type=float, help="episode length in s (default: dm_control's)")
    _add_planner_flags(
        p, "--n-particles", "--n-iterations", "--elite-mean", "--precision", "--uncertainty-penalty", "--reward-option"
    )
    p.add_argument("--unit-pairs", action="store_true", help=UNIT_PAIRS_HELP + "; also for a model trained without")
    p.add_argument(
        "--workers",
        type=int,
        default=1,
        help="processes playing episodes at once (same results as 1); --threads is then each one's, default the "
        "cores / --workers",
    )
    p.add_argument("--threads", type=int, help=THREADS_HELP)
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=_cmd_evaluate)

    p = sub.add_parser("collect", help="train an SB3 agent, roll out its snapshots, write a Minari dataset")
    p.add_argument("--task", required=True, help="e.g. cartpole-swingup")
    p.add_argument("--algo", default="sac", choices=["sac", "td3", "ppo", "tqc"])
    p.add_argument("--timesteps", type=int, default=100_000, help="training control steps (the dataset's steps)")
    p.add_argument("--snapshots", type=int, default=5, help="policy snapshots, evenly spaced, the first early")
    p.add_argument("--episodes-per-snapshot", type=int, default=100)
    p.add_argument("--first-snapshot", type=int, help="timestep of the first snapshot (default 2%% of training)")
    p.add_argument("--snapshot-steps", help="explicit snapshot timesteps, comma separated (overrides the above)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--control-dt", type=float, help="env control step in s (default: dm_control's)")
    p.add_argument("--time-limit-s", type=float, help="episode length in s (default: dm_control's)")
    p.add_argument("--reward", choices=["dense", "task"], help="the reward trained on (both are recorded)")
    p.add_argument("--n-envs", type=int, default=1, help="training envs (DummyVecEnv)")
    p.add_argument("--action-repeat", type=int, default=1, help="control steps per agent decision (all recorded)")
    p.add_argument("--hyperparams", help="algorithm kwargs as JSON, e.g. '{\"learning_starts\": 1000}'")
    p.add_argument("--deterministic", action="store_true", help="roll out mean actions instead of sampling")
    p.add_argument(
        "--rollout-noise-std",
        type=float,
        default=0.0,
        help="noise added to every rollout action (x action half-range; training untouched)",
    )
    p.add_argument(
        "--rollout-noise-correlation-s", type=float, default=0.0, help="the rollout noise's correlation time in s"
    )
    p.add_argument(
        "--snapshots-from",
        metavar="FOLDER",
        help="roll out this finished collection's snapshots instead of training (same training settings)",
    )
    p.add_argument("--dataset-id", help="Minari id (default mbrl_gym/<task>-<algo>-v0)")
    p.add_argument("--log-transitions", action="store_true", help="also store every training transition")
    p.add_argument("--device", default="cpu", help="torch device of the agent: cpu, cuda, cuda:N or auto")
    p.add_argument("--threads", type=int, help=THREADS_HELP)
    p.add_argument("--out", help="collection folder (default runs/collect/<task>-<algo>-seed<seed>); reruns resume")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=_cmd_collect)

    p = sub.add_parser("train-model", help="train a dynamics ensemble on a collected dataset")
    p.add_argument("--dataset", required=True, help="a collect output folder, a Minari dataset folder or id")
    p.add_argument("--kind", choices=["deterministic", "stochastic"], default="deterministic")
    p.add_argument("--out", help="run folder (default runs/models/<kind>); reruns resume")
    p.add_argument("--snapshots", type=int, nargs="+", help="train on these snapshots' episodes only")
    p.add_argument(
        "--add-episodes",
        nargs="+",
        metavar="EVAL_FOLDER",
        help="also train on these evaluation folders' episodes (e.g. the true model's), split 80/20 by episode",
    )
    p.add_argument(
        "--added-share",
        type=float,
        help="with --add-episodes: their share of every batch and of the validation (default: all windows alike)",
    )
    p.add_argument("--horizon", type=int, help="multi-step loss horizon H (default: Table 1)")
    p.add_argument("--schedule", choices=["constant", "linear"], help="grow H linearly over training")
    p.add_argument("--input-noise", type=float, help="input noise lambda (default: Table 1)")
    p.add_argument("--updates", type=int, help="gradient updates")
    p.add_argument("--eval-every", type=int, help="updates between validations and checkpoints")
    p.add_argument("--members", type=int, help="ensemble members")
    p.add_argument("--hidden", type=int, nargs="+", help="hidden layer widths, e.g. 128 128")
    p.add_argument("--dt", type=float, help="model time step in s (a multiple of the data's)")
    p.add_argument("--seed", type=int)
    p.add_argument("--device", help="auto (default: CUDA where present), cpu, cuda or cuda:N")
    p.add_argument(
        "--precision",
        choices=["fp32", "bf16", "auto"],
        help="update arithmetic (default fp32); bf16 pays only on a GPU or a CPU with AMX/AVX512-BF16",
    )
    p.add_argument("--fused-update", action="store_true", help="Adam as one fused kernel per update")
    p.add_argument("--lr-warmup", type=int, help=LR_WARMUP_HELP)
    p.add_argument("--weight-averaging", type=float, help=WEIGHT_AVERAGING_HELP)
    p.add_argument("--clip-limits", action="store_true", help=CLIP_LIMITS_HELP)
    p.add_argument("--unit-pairs", action="store_true", help=UNIT_PAIRS_HELP)
    p.add_argument("--threads", type=int, help=THREADS_HELP)
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=_cmd_train_model)

    p = sub.add_parser(
        "rank-plans", help="does a model rank the planner's candidate plans as the simulator does, at dataset states"
    )
    p.add_argument("--model", required=True, help="a trained model.pt or its run folder")
    p.add_argument("--dataset", help="a collect output folder (it stores the simulator states)")
    p.add_argument(
        "--states-from",
        choices=["dataset", "model", "true"],
        default="dataset",
        help="rank at the dataset's states, or at those of episodes planned with the model itself or the true model",
    )
    p.add_argument("--episodes", type=int, default=1, help="planner episodes (with --states-from model or true)")
    p.add_argument("--time-limit-s", type=float, default=2.0, help="their length in s")
    p.add_argument("--task", help="the task whose reward to rank by (default: the model's)")
    p.add_argument("--split", choices=["test", "train", "all"], default="test", help="the dataset's episodes used")
    p.add_argument("--snapshots", type=int, nargs="+", help="only these snapshots' episodes")
    p.add_argument("--states", type=int, default=50, help="dataset states checked")
    p.add_argument("--seed", type=int, default=0, help="seeds the states drawn and the candidates")
    p.add_argument(
        "--around",
        choices=["middle", "taken"],
        default="middle",
        help="draw the candidates around the middle of the action bounds (a first replan) or the actions the "
        "episode took next (a warm-started planner mid-episode)",
    )
    _add_planner_flags(p, "--n-particles", "--noise-std", "--precision", "--uncertainty-penalty", "--reward-option")
    p.add_argument("--unit-pairs", action="store_true", help=UNIT_PAIRS_HELP + "; also for a model trained without")
    p.add_argument("--device", default="cpu", help="torch device of the model: cpu, cuda, cuda:N or auto")
    p.add_argument("--out", help="write the summary and per-state results to this JSON file")
    p.add_argument("--threads", type=int, help=THREADS_HELP)
    p.set_defaults(func=_cmd_rank_plans)

    p = sub.add_parser(
        "demo", help="the whole pipeline on a small default: dataset, model, planning with it and the true model"
    )
    p.add_argument("--task", default="cartpole-swingup")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--seconds", type=float, help="episode length in s (default: dm_control's)")
    p.add_argument("--quick", action="store_true", help="a seconds-long smoke version")
    p.add_argument("--out", help="output folder (default runs/demo/<task>); reruns resume")
    p.add_argument("--threads", type=int, help=THREADS_HELP)
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=_cmd_demo)

    p = sub.add_parser("experiment", help="run one of the paper's studies (datasets, models, evaluations), resumable")
    p.add_argument("name", nargs="?", help="the study, e.g. det-vs-sto (--list shows them)")
    p.add_argument("--list", action="store_true", help="list the experiments and exit")
    p.add_argument(
        "--quick", action="store_true", help="the smoke-test size: tiny dataset, few updates, 0.2 s episodes"
    )
    p.add_argument("--tasks", nargs="+", help="tasks to plan on instead of the study's")
    p.add_argument("--seeds", type=int, nargs="+", help="seeds instead of the study's")
    p.add_argument("--backend", choices=["local", "ray"], default="local")
    p.add_argument("--address", help="Ray cluster address (default: start a local Ray)")
    p.add_argument("--workers", type=int, default=1, help="local worker processes (1: in this process)")
    p.add_argument(
        "--threads", type=int, help="threads per worker (torch, OpenMP and MuJoCo); default: the cores / --workers"
    )
    p.add_argument("--out", help="results folder (default runs/experiments/<name>[-quick]); reruns skip finished runs")
    p.add_argument("--dataset", action="append", metavar="TASK=PATH", help="use this collection for TASK")
    # A stated size between --quick and the paper's; a variant's own overrides still win (multi-step keeps its H).
    p.add_argument("--episodes", type=int, help="evaluation episodes per run instead of the study's")
    p.add_argument("--time-limit-s", type=float, help="evaluation episode length in s (default: dm_control's)")
    p.add_argument("--updates", type=int, help="gradient updates per model instead of Table 1's")
    p.add_argument("--eval-every", type=int, help="updates between validations and checkpoints")
    p.add_argument("--hidden", type=int, nargs="+", help="hidden layer widths of every model, e.g. 256 256")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=_cmd_experiment)

    p = sub.add_parser("learn", help="model-based control in the loop: MPC on a model retrained on its own data")
    p.add_argument("--task", required=True, help="e.g. cartpole-swingup")
    p.add_argument("--timesteps", type=int, required=True, help="environment steps in all (a rerun continues)")
    p.add_argument("--init-dataset", help="start from this dataset (a collect folder, Minari id or path)")
    p.add_argument(
        "--init-model", help="first training continues from this trained model (a train-model folder or model.pt)"
    )
    p.add_argument(
        "--own-data-fraction",
        type=float,
        help="with --init-dataset: share of each batch from the agent's own episodes (default: all windows alike)",
    )
    p.add_argument("--initial-episodes", type=int, help="random episodes before the first model (default 1)")
    p.add_argument(
        "--initial-noise-beta",
        type=float,
        help="colour of the random episodes' actions: 0 white (uniform per step, default), 2 smooth sweeps",
    )
    p.add_argument("--episodes-per-round", type=int, help="MPC episodes between trainings (default 1)")
    p.add_argument("--updates-per-round", type=int, help="gradient updates per training (default 4000)")
    p.add_argument(
        "--validation-every",
        type=int,
        help="hold out one in N 1 s blocks for validation (default 5); 0: train on all data, keep the final weights",
    )
    p.add_argument("--warm-start", action="store_true", help="continue from the previous round's weights")
    p.add_argument(
        "--multi-step-horizon",
        type=int,
        help="H of each round's multi-step loss (default: Table 1's, at most 5)",
    )
    p.add_argument(
        "--keep",
        choices=["best", "last"],
        default="best",
        help="each round's model: the best validation, stopping early (default), or the final weights of all updates",
    )
    p.add_argument("--lr-warmup", type=int, help=LR_WARMUP_HELP)
    p.add_argument("--weight-averaging", type=float, help=WEIGHT_AVERAGING_HELP)
    _add_planner_flags(
        p, "--uncertainty-penalty", "--reward-option", "--n-particles", "--n-iterations", "--elite-mean", "--horizon-s"
    )
    p.add_argument("--optimism", type=float, default=0.0, help="lambda magnitude of the optimistic first rounds")
    p.add_argument("--optimism-rounds", type=int, default=0, help="MPC rounds planned with -|--optimism|")
    p.add_argument("--clip-limits", action="store_true", help=CLIP_LIMITS_HELP)
    p.add_argument("--unit-pairs", action="store_true", help=UNIT_PAIRS_HELP)
    p.add_argument(
        "--terminal-value",
        action="store_true",
        help="refit a value V on the data every round and add it at the end of each plan (use a short --horizon-s)",
    )
    p.add_argument(
        "--value-updates",
        type=int,
        help=f"V's updates per round, from the last round's V (default {VALUE_UPDATES_PER_ROUND})",
    )
    p.add_argument("--control-dt", type=float, help="env control step in s (default: Table 1 replan interval)")
    p.add_argument("--step-s", type=float, help="control, replan and model step in s, all at once (default: Table 1's)")
    p.add_argument("--time-limit-s", type=float, help="episode length in s (default: dm_control's)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--device", default="cpu", help="torch device of the model: cpu, cuda, cuda:N or auto")
    p.add_argument("--out", help="run folder (default runs/learn/<task>-seed<seed>); reruns resume")
    p.add_argument("--threads", type=int, help=THREADS_HELP)
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=_cmd_learn)

    p = sub.add_parser("distill", help="distil an agent's MPC into a fast SB3 policy (behaviour cloning + DAgger)")
    p.add_argument("--agent", required=True, help="a saved MPCAgent (.zip) or an agent's run folder")
    p.add_argument("--out", required=True, help="run folder; reruns resume, another config is refused")
    p.add_argument("--iterations", type=int, help="DAgger iterations after the first fit (default 2)")
    p.add_argument("--bc-episodes", type=int, help="teacher episodes labelled for the first fit (default 2)")
    p.add_argument("--episodes-per-iteration", type=int, help="episodes labelled per DAgger iteration (default 1)")
    p.add_argument("--eval-episodes", type=int, help="student episodes scored after each fit (default 5)")
    p.add_argument(
        "--teacher-noise",
        type=float,
        help="std of noise on the teacher's executed actions, in half action ranges; labels stay clean (default 0)",
    )
    p.add_argument(
        "--clean-bc-episodes",
        type=int,
        help="the first BC episodes that run without --teacher-noise (default 0: all noisy)",
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, help=THREADS_HELP)
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=_cmd_distill)

    p = sub.add_parser("report", help="tables and figures of an experiment's results folder")
    p.add_argument("results_dir", help="the folder `mbrl-gym experiment` wrote")
    p.set_defaults(func=_cmd_report)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (ValueError, FileNotFoundError) as error:
        print(f"mbrl-gym {args.command}: error: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
