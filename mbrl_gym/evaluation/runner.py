"""Evaluate a planner on a task over several episodes: resumable, logged, plotted."""

from __future__ import annotations

import contextlib
import csv
import io
import json
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np

from mbrl_gym.common.config import JsonConfig
from mbrl_gym.common.device import resolve_device
from mbrl_gym.common.io import atomic_write_bytes, atomic_write_text
from mbrl_gym.common.plotting import pyplot, save_figure
from mbrl_gym.common.run_folder import RunFolder, comparable
from mbrl_gym.common.threads import available_cores, check_threads, configure_threads, default_threads
from mbrl_gym.common.versions import library_versions, machine_record
from mbrl_gym.data.episode import Episode
from mbrl_gym.envs.dmc_env import DMCEnv
from mbrl_gym.envs.task_spec import env_id, parse_task_name
from mbrl_gym.evaluation.episodes import EpisodeResult, run_episode, summarize
from mbrl_gym.planning.config import TRUE_MODEL, PlannerConfig, planner_preset
from mbrl_gym.planning.mpc_policy import MPCPolicy, learned_model_policy, true_model_policy

if TYPE_CHECKING:
    from mbrl_gym.data.loader import EpisodeDataset
    from mbrl_gym.planning.learned import LearnedDynamics


@dataclass(frozen=True)
class EvaluationConfig(JsonConfig):
    """What an evaluation run is: task, model, episodes and the environment's timing.

    Attributes:
        task: e.g. ``"cartpole-swingup"``.
        model: ``TRUE_MODEL`` (``"true"``: the simulator), or the path of a trained model (``model.pt`` or its
            run folder, as ``mbrl-gym train-model`` writes).
        episodes: number of episodes, seeds ``seed, seed + 1, ...``.
        seed: first environment seed; the planner of the episode from environment seed ``s`` is seeded with
            ``s`` too, so ``seed=3, episodes=2`` plays the last two episodes of ``seed=0, episodes=5``.
        control_dt: the environment's control step; default the planner's replan interval
            (the paper's setting), else a learned model's data step, else dm_control's.
        time_limit_s: episode length; default dm_control's full length.
        n_threads: MuJoCo threads for true-model rollouts; None: the thread policy
            (``mbrl_gym.common.threads.default_threads``). Torch's threads are the process's
            (``configure_threads``; the CLI's ``--threads`` sets both). With ``workers > 1``, each worker's
            threads (torch's too); None: the cores this process may use, shared out among the workers.
        workers: processes playing episodes at once (1: this process). Each episode depends on its seed
            alone, so the results are those of ``workers=1``, finished sooner on a machine with the cores.
            Recorded only where above 1, and not part of what a rerun must match.
        device: torch device of a learned model (``"cpu"``, ``"cuda"``; ``"auto"``: CUDA when present).
        project_unit_pairs: a learned model keeps its predictions of the task's (cosine, sine) pairs on the unit
            circle (``ModelConfig.unit_pairs``), also one trained without it. Recorded only where set.
    """

    task: str
    model: str = TRUE_MODEL
    episodes: int = 3
    seed: int = 0
    control_dt: float | None = None
    time_limit_s: float | None = None
    n_threads: int | None = None
    device: str = "cpu"
    project_unit_pairs: bool = False
    workers: int = 1

    def _validate(self) -> None:
        parse_task_name(self.task)  # ValueError naming an unknown task; kept as given, as saved folders record it
        if not self.model:
            raise ValueError(f"EvaluationConfig.model must be {TRUE_MODEL!r} or the path of a trained model, got ''")
        if self.episodes < 1:
            raise ValueError(f"EvaluationConfig.episodes must be >= 1, got {self.episodes}")
        if self.seed < 0:
            raise ValueError(f"EvaluationConfig.seed must be >= 0, got {self.seed}")
        self._require_positive_seconds("control_dt", "time_limit_s")
        if self.n_threads is not None and self.n_threads < 1:
            raise ValueError(f"EvaluationConfig.n_threads must be >= 1, got {self.n_threads}")
        if self.workers < 1:
            raise ValueError(f"EvaluationConfig.workers must be a positive number of processes, got {self.workers}")
        if self.project_unit_pairs and self.model == TRUE_MODEL:
            raise ValueError("EvaluationConfig.project_unit_pairs constrains a learned model; the simulator needs none")

    def to_dict(self) -> dict[str, Any]:
        """The fields as a dict; ``project_unit_pairs`` and ``workers`` only where set (they came later), so
        earlier folders resume and experiment hashes stay."""
        fields = super().to_dict()
        if not fields["project_unit_pairs"]:
            del fields["project_unit_pairs"]
        if fields["workers"] == 1:
            del fields["workers"]
        return fields


def evaluate(
    config: EvaluationConfig,
    planner: PlannerConfig | None = None,
    out_dir: str | Path | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    """Run ``config.episodes`` episodes and return the summary; with ``out_dir``, write
    ``config.json``, ``episodes.jsonl`` (one line per finished episode; a rerun skips them),
    ``trajectories/seed_<seed>.npz`` (each episode's observations, actions and rewards; read them with
    ``episode_trajectories``), ``episodes.csv``, ``summary.json``, a reward-discrepancy histogram and
    TensorBoard logs.

    The task, the model, its device and the timing are all checked before ``out_dir`` is touched. A
    folder holding finished episodes is resumed by the same evaluation only (more or fewer episodes
    are fine; the threads are not part of it) and refused otherwise, naming the fields that differ. A
    folder without finished episodes (a run that failed before its first episode ended) may be
    reused by any evaluation.

    Args:
        config: what to run.
        planner: the planner's settings; default the Table 1 preset of the task.
        out_dir: the run folder (created); None keeps the results in memory only.
        progress: a tqdm bar over the episodes' steps.

    Returns:
        The summary: task, model and ``summarize``'s statistics.
    """
    domain, task = parse_task_name(config.task)
    name = f"{domain}-{task}"
    planner = planner_preset(name) if planner is None else planner
    model_record = _model_record(config.model) if config.model != TRUE_MODEL else None
    # Built here also where workers play the episodes: every error shows before the folder is touched.
    env, policy, env_kwargs = episode_setup(config, planner)
    folder = None
    seeds = [config.seed + i for i in range(config.episodes)]
    try:
        record = {"evaluation": config.to_dict(), "planner": planner.to_dict(), "env_kwargs": env_kwargs}
        if model_record is not None:
            record["learned_model"] = model_record
        folder = _EvaluationFolder(Path(out_dir), record) if out_dir is not None else None
        done = dict(folder.finished) if folder is not None else {}
        todo = [s for s in seeds if s not in done]
        steps = _dmc(env).max_episode_steps or 0
        with _progress_bar(progress and bool(todo), steps * len(todo), f"{name} ({config.model})") as bar:
            if config.workers > 1 and len(todo) > 1:
                played = episodes_in_workers(config, planner, todo, keep_trajectory=folder is not None, progress=bar)
            else:
                played = _episodes_here(env, policy, todo, keep_trajectory=folder is not None, progress=bar)
            for result in played:
                done[result.seed] = result
                if folder is not None:
                    folder.add(result, [done[s] for s in seeds if s in done])
        results = [done[s] for s in seeds]
        summary = {"task": name, "model": config.model, **summarize(results)}
        if folder is not None:
            folder.write_summary(results, summary, f"{name} ({config.model} model)")
    finally:
        env.close()
        if folder is not None:
            folder.close()
    return summary


def _episodes_here(
    env: gym.Env, policy: MPCPolicy, seeds: list[int], keep_trajectory: bool, progress: Any
) -> Iterator[EpisodeResult]:
    """Each seed's episode in this process, in turn."""
    for seed in seeds:
        # Each episode's planner starts from its own environment seed, not from where the last episode
        # left the stream, so a resumed, split or parallel evaluation repeats an uninterrupted one.
        policy.set_random_seed(seed)
        yield run_episode(env, policy, seed, progress=progress, keep_trajectory=keep_trajectory)


def episode_setup(config: EvaluationConfig, planner: PlannerConfig) -> tuple[gym.Env, MPCPolicy, dict[str, Any]]:
    """The environment and the policy that play ``config``'s episodes, and the environment's ``gym.make``
    arguments (the caller closes the env)."""
    domain, task = parse_task_name(config.task)
    name = f"{domain}-{task}"
    dynamics = _learned_dynamics(config, planner, name) if config.model != TRUE_MODEL else None
    env_kwargs = _env_kwargs(config, planner, dynamics)
    env = gym.make(env_id(domain, task), **env_kwargs)
    try:
        return env, _policy(env, config, planner, dynamics, name), env_kwargs
    except BaseException:
        env.close()
        raise


def episodes_in_workers(
    config: EvaluationConfig, planner: PlannerConfig, seeds: list[int], keep_trajectory: bool, progress: Any
) -> Iterator[EpisodeResult]:
    """Each seed's episode in a pool of ``config.workers`` spawned processes, in the order they finish.

    Spawned, not forked: forking a process that already runs torch's and MuJoCo's threads can deadlock. Each
    worker builds its environment and policy once and plays one seed at a time, seeded as ``_episodes_here``
    seeds them. A failed episode raises here once the episodes already running have been handed on; the
    pool's processes end with the generator. A script that calls this must do so under
    ``if __name__ == "__main__":``, since each spawned worker imports it.
    """
    import concurrent.futures as cf
    import multiprocessing

    workers = min(config.workers, len(seeds))
    threads = config.n_threads or max(1, available_cores() // workers)
    pool = cf.ProcessPoolExecutor(
        max_workers=workers,
        mp_context=multiprocessing.get_context("spawn"),
        initializer=_start_worker,
        initargs=(config.replace(n_threads=threads, workers=1), planner, threads),
    )
    try:
        pending = {pool.submit(_play_in_worker, seed, keep_trajectory) for seed in seeds}
        failure: BaseException | None = None
        while pending:
            finished, pending = cf.wait(pending, return_when=cf.FIRST_COMPLETED)
            for future in finished:
                if future.cancelled():
                    continue
                error = future.exception()
                if error is not None:
                    if failure is None:
                        failure = error
                        for waiting in pending:  # those not started; the running ones finish and are kept
                            waiting.cancel()
                    continue
                result = future.result()
                if progress is not None:
                    progress.update(result.steps)
                yield result
        if isinstance(failure, cf.process.BrokenProcessPool):
            raise RuntimeError(
                f"an evaluation worker process died ({failure}); a script that evaluates with workers > 1 must "
                "call evaluate under `if __name__ == '__main__':` (the workers are spawned and import the script), "
                "and each worker needs the memory of one evaluation"
            ) from failure
        if failure is not None:
            raise failure
    finally:
        pool.shutdown(wait=False, cancel_futures=True)


# The environment and policy of this worker process, built once by ``_start_worker``.
_WORKER: dict[str, Any] = {}


def _start_worker(config: EvaluationConfig, planner: PlannerConfig, threads: int) -> None:
    configure_threads(threads)
    env, policy, _ = episode_setup(config, planner)
    _WORKER.update(env=env, policy=policy)


def _play_in_worker(seed: int, keep_trajectory: bool) -> EpisodeResult:
    (result,) = _episodes_here(_WORKER["env"], _WORKER["policy"], [seed], keep_trajectory, progress=None)
    return result


def _learned_dynamics(config: EvaluationConfig, planner: PlannerConfig, task: str) -> LearnedDynamics:
    """The learned model of ``config`` on its device, in the planner's precision (a clear error for a
    missing device or checkpoint)."""
    from mbrl_gym.planning.learned import LearnedDynamics

    device = resolve_device(config.device, "EvaluationConfig.device")
    return LearnedDynamics.from_checkpoint(
        config.model,
        task=task,
        device=str(device),
        seed=config.seed,
        precision=planner.precision,
        project_unit_pairs=config.project_unit_pairs,
        reward_options=planner.reward_options,
    )


def _env_kwargs(config: EvaluationConfig, planner: PlannerConfig, dynamics: LearnedDynamics | None) -> dict[str, Any]:
    """The environment's control step and episode length, as ``gym.make`` keyword arguments."""
    control_dt = config.control_dt
    if control_dt is None:
        control_dt = planner.replan_interval_s
    if control_dt is None and dynamics is not None:
        # No preset step (a task without a Table 1 entry): the step of the data the model learned from.
        control_dt = dynamics.dt / dynamics.action_substeps
    env_kwargs: dict[str, Any] = {}
    if control_dt is not None:
        env_kwargs["control_timestep"] = control_dt
    if config.time_limit_s is not None:
        env_kwargs["time_limit_s"] = config.time_limit_s
    return env_kwargs


def _dmc(env: gym.Env) -> DMCEnv:
    base = env.unwrapped
    if not isinstance(base, DMCEnv):
        raise TypeError(f"expected an mbrl_gym DMCEnv under the wrappers, got {type(base).__name__}")
    return base


def _policy(
    env: gym.Env, config: EvaluationConfig, planner: PlannerConfig, dynamics: LearnedDynamics | None, task: str
) -> MPCPolicy:
    """The planner over the simulator of ``env`` (``dynamics`` None) or over the learned model."""
    if dynamics is None:
        n_threads = check_threads(config.n_threads, "EvaluationConfig.n_threads") or default_threads()
        return true_model_policy(env, planner, seed=config.seed, n_threads=n_threads)
    return learned_model_policy(dynamics, planner, task=task, control_dt=_dmc(env).control_dt, seed=config.seed)


@contextlib.contextmanager
def _progress_bar(show: bool, total: int, description: str) -> Iterator[Any]:
    """A tqdm bar over ``total`` steps where ``show``, else None."""
    if not show:
        yield None
        return
    from tqdm.auto import tqdm

    bar = tqdm(total=total, desc=description, unit="step", mininterval=2)
    try:
        yield bar
    finally:
        bar.close()


# Fields that change how fast an evaluation runs, not what it computes: a rerun may change them.
_NOT_COMPARED = ("episodes", "n_threads", "workers")
_REMEDY = "use a new --out folder or delete this one"
EPISODES_FILE = "episodes.jsonl"
TRAJECTORIES_DIR = "trajectories"


def _compared(record: dict[str, Any]) -> dict[str, Any]:
    """The part of a folder's record a rerun must match: all but versions, machine and ``_NOT_COMPARED``."""
    plain = comparable(record)
    for name in _NOT_COMPARED:
        plain.get("evaluation", {}).pop(name, None)
    return plain


class _EvaluationFolder:
    """An evaluation's run folder, claimed for ``record``: its finished episodes, the episode log,
    TensorBoard and the summary files.

    A folder with finished episodes must hold the same evaluation (``ValueError`` naming the fields
    that differ; or saying the config is gone); one without any is taken over, its ``config.json``
    rewritten. Versions and the machine are rewritten on every run.

    Args:
        out: the folder (created).
        record: the evaluation, planner, environment arguments and learned model, as JSON values.
    """

    def __init__(self, out: Path, record: dict[str, Any]):
        self.folder = RunFolder(out, "evaluation", remedy=_REMEDY).create()
        # Held until close(): a second process on the folder would run the same episodes again, maybe with
        # another model (the config it claims replaces the first's), and interleave its lines with ours.
        self._held = contextlib.ExitStack()
        self._held.enter_context(self.folder.lock())
        try:
            self._open(out, record)
        except BaseException:
            self._held.close()
            raise

    def _open(self, out: Path, record: dict[str, Any]) -> None:
        finished = _read_episodes(self.folder.path(EPISODES_FILE))
        if finished and self.folder.saved_config() is None:
            raise ValueError(
                f"{out} holds {len(finished)} finished episode(s) but no config.json, so they cannot be "
                f"matched to this evaluation; {_REMEDY}"
            )
        self.folder.claim(
            {**record, "versions": library_versions(), "machine": machine_record()},
            compared=_compared,
            has_results=bool(finished),
            results=f"{len(finished)} finished episode(s)",
        )
        self.finished = {r.seed: r for r in finished}
        from torch.utils.tensorboard import SummaryWriter

        self.writer = SummaryWriter(str(self.folder.path("tensorboard")))

    def add(self, result: EpisodeResult, finished: list[EpisodeResult]) -> None:
        """Append a finished episode to the log (atomically) and to TensorBoard, its trajectory beside it, and
        rewrite ``episodes.csv`` with ``finished`` (the evaluation's episodes so far), to read while it runs."""
        if result.trajectory is not None:
            # Before the log line: an episode the log lists always has its trajectory.
            atomic_write_bytes(trajectory_path(self.folder.path(), result.seed), result.trajectory.to_npz_bytes())
        path = self.folder.path(EPISODES_FILE)
        # Rewritten whole and renamed: a crash mid-write never leaves a torn line.
        lines = path.read_text() if path.exists() else ""
        atomic_write_text(path, lines + json.dumps(result.to_dict()) + "\n")
        self.writer.add_scalar("eval/score", result.score, result.seed)
        self.writer.add_scalar("eval/task_score", result.task_score, result.seed)
        self.writer.add_scalar("eval/replan_time_s", result.replan_time_s, result.seed)
        self.writer.add_histogram("eval/reward_discrepancy", np.asarray(result.reward_discrepancy), result.seed)
        atomic_write_text(self.folder.path("episodes.csv"), _episodes_csv(finished))

    def close(self) -> None:
        self.writer.close()
        self._held.close()

    def write_summary(self, results: list[EpisodeResult], summary: dict[str, Any], title: str) -> None:
        """``summary.json``, ``episodes.csv`` and the reward-discrepancy histogram."""
        self.folder.write_json("summary.json", summary)
        atomic_write_text(self.folder.path("episodes.csv"), _episodes_csv(results))
        _plot_discrepancy(results, self.folder.path("reward_discrepancy.png"), title)


def _model_record(model: str) -> dict[str, Any]:
    """What identifies a learned model in an evaluation's config: its file and a content hash,
    so resuming with a retrained model at the same path is refused."""
    import hashlib

    from mbrl_gym.models.checkpoint import checkpoint_path

    path = checkpoint_path(model)
    if not path.is_file():
        raise FileNotFoundError(
            f"model {model!r}: no such checkpoint (give {TRUE_MODEL!r} or a model.pt / its run folder)"
        )
    digest = hashlib.sha256(path.read_bytes()).hexdigest()[:16]
    return {"path": str(path), "sha256_16": digest}


def trajectory_path(out_dir: str | Path, seed: int) -> Path:
    """Where an evaluation folder keeps the trajectory of its episode from environment seed ``seed``."""
    return Path(out_dir) / TRAJECTORIES_DIR / f"seed_{seed:06d}.npz"


def episode_trajectories(out_dir: str | Path) -> dict[int, Episode]:
    """The trajectories of an evaluation folder's finished episodes, by environment seed (episodes
    finished before the folder kept trajectories have none and are left out).

    Raises:
        ValueError: a trajectory file is unreadable; names the file.
    """
    return {
        r.seed: Episode.from_npz(p)
        for r in finished_episodes(out_dir)
        if (p := trajectory_path(out_dir, r.seed)).is_file()
    }


def evaluation_episodes(*out_dirs: str | Path) -> EpisodeDataset:
    """The kept trajectories of one or more evaluation folders of a task as one dataset of episodes, to train a
    model on what a planner did (``train_from_dataset(added=...)``, ``mbrl-gym train-model --add-episodes``): a
    true-model planner's episodes hold the states and actions of the task done well.

    The episodes are in the folders' order, each folder's by environment seed, and carry no snapshot; the
    ``DatasetInfo`` names the folders, the task and the environment's control step their ``config.json`` records.

    Raises:
        FileNotFoundError: a path holds no evaluation's ``config.json``.
        ValueError: no folder given; folders of other tasks or control steps; a folder without a finished
            episode's trajectory; an unreadable trajectory file.
    """
    from mbrl_gym.data.loader import DatasetInfo, EpisodeDataset

    if not out_dirs:
        raise ValueError("evaluation_episodes needs at least one evaluation folder")
    episodes: list[Episode] = []
    first: dict[str, Any] | None = None
    for out_dir in out_dirs:
        folder = Path(out_dir)
        record = RunFolder(folder, "evaluation").saved_config()
        if record is None or "evaluation" not in record:
            raise FileNotFoundError(f"{folder} is not an evaluation folder (no config.json of `mbrl-gym evaluate`)")
        timing = {
            "task": record["evaluation"]["task"],
            "control_dt": record.get("env_kwargs", {}).get("control_timestep"),
        }
        if first is None:
            first = timing
        elif timing != first:
            raise ValueError(
                f"evaluation folder {folder} is of {timing['task']} at a control step of {timing['control_dt']} s, "
                f"{out_dirs[0]} of {first['task']} at {first['control_dt']} s: give folders of one task and step"
            )
        by_seed = episode_trajectories(folder)
        if not by_seed:
            raise ValueError(
                f"evaluation folder {folder} has no finished episode with a kept trajectory; let it finish an episode"
            )
        episodes += [replace(episode, seed=seed) for seed, episode in sorted(by_seed.items())]
    assert first is not None
    episodes = [replace(episode, id=i) for i, episode in enumerate(episodes)]
    info = DatasetInfo(
        dataset_id="evaluation " + " + ".join(str(Path(d)) for d in out_dirs),
        path=Path(out_dirs[0]),
        task=first["task"],
        env_id=None,
        obs_dim=int(episodes[0].observations.shape[1]),
        action_dim=int(episodes[0].actions.shape[1]),
        control_dt=first["control_dt"],
        physics_dt=None,
        metadata={"evaluations": [str(Path(d)) for d in out_dirs], "seeds": [e.seed for e in episodes]},
    )
    return EpisodeDataset(episodes, info)


def finished_episodes(out_dir: str | Path, seeds: Iterable[int] | None = None) -> list[EpisodeResult]:
    """The episodes an evaluation folder has finished, by seed (all of them, or those of ``seeds``).

    Raises:
        ValueError: a line of ``episodes.jsonl`` is not an episode record; names the line.
    """
    results = _read_episodes(Path(out_dir) / EPISODES_FILE)
    wanted = None if seeds is None else set(seeds)
    return sorted((r for r in results if wanted is None or r.seed in wanted), key=lambda r: r.seed)


def _read_episodes(path: Path) -> list[EpisodeResult]:
    if not path.exists():
        return []
    results = []
    for number, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip():
            continue
        try:
            results.append(EpisodeResult(**json.loads(line)))
        except (json.JSONDecodeError, TypeError) as error:
            raise ValueError(
                f"{path}:{number} is not an episode record ({error}); delete the line to rerun it"
            ) from None
    return results


def _episodes_csv(results: list[EpisodeResult]) -> str:
    buffer = io.StringIO()
    columns = ["seed", "score", "task_score", "steps", "wall_s", "replan_time_s"]
    writer = csv.writer(buffer)
    writer.writerow(columns)
    for r in results:
        writer.writerow([getattr(r, c) for c in columns])
    return buffer.getvalue()


def _plot_discrepancy(results: list[EpisodeResult], path: Path, title: str) -> None:
    plt = pyplot()

    values = np.concatenate([np.asarray(r.reward_discrepancy) for r in results])
    fig, ax = plt.subplots(figsize=(5, 3.2))
    ax.hist(values, bins=60, range=(-1, 1), color="tab:blue")
    ax.axvline(0, color="k", lw=0.8)
    ax.set_xlabel("predicted - observed reward per step")
    ax.set_ylabel("steps")
    ax.set_title(f"Reward discrepancy: {title}")
    fig.tight_layout()
    save_figure(fig, path)
