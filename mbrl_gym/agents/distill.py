"""Distil a planner into a fast SB3 policy: behaviour cloning of its actions, then DAgger.

Notes 3.4 ("Distillation"): the planner's decisions on the states it visits are a dataset; a policy
network fitted to them by behaviour cloning acts without planning. A cloned policy drifts off the
teacher's states, where it was never taught, so DAgger lets the student (mixed with the teacher, with
a probability ``beta`` that decays) act, has the teacher label every state the student visited, adds
those labels to the data and fits the student again. ``DistillConfig.teacher_noise`` is the other
remedy (DART): the teacher's executed actions are perturbed, its labels are not, so its data already
hold the states next to its own path and the actions that lead back to it.

The student is the actor of an SB3 ``TD3`` (``agents.student``), so ``TD3.load(path).predict(obs,
deterministic=True)`` runs it with no planner and no mbrl_gym code; the schedule is a ``DistillConfig``
(``agents.config``).

``distill`` is generic: the teacher is anything with SB3's ``predict`` (an ``MPCPolicy``, an agent),
called once per step along each episode with ``episode_start`` at its first step, so a planner's warm
start follows the trajectory it labels.
"""

from __future__ import annotations

import contextlib
import copy
import hashlib
import io
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np
import torch

from mbrl_gym.agents.config import DistillConfig
from mbrl_gym.agents.student import PredictTimings, Student, build_student, time_predict
from mbrl_gym.common.io import atomic_write_bytes
from mbrl_gym.common.run_folder import RunFolder
from mbrl_gym.data.rollout import Predictor, record_episode
from mbrl_gym.data.wrappers import derive_seed
from mbrl_gym.planning.mpc_policy import MPCPolicy

if TYPE_CHECKING:
    from stable_baselines3 import TD3

__all__ = [
    "DistillConfig",
    "DistillResult",
    "PredictTimings",
    "build_student",
    "distill",
    "time_predict",
]

PROGRESS_FILE = "progress.json"
SUMMARY_FILE = "summary.json"
STUDENT_FILE = "student.zip"
ITERATIONS_DIR = "iterations"
# A teacher's action may exceed the env's bounds by this fraction of the range (float32 rounding of a
# clipped action) before it is refused.
BOUNDS_TOLERANCE = 1e-5


@dataclass
class DistillResult:
    """What ``distill`` produced.

    Attributes:
        model: the student, an SB3 ``TD3`` whose actor is the distilled policy (its critics are untrained).
        observations: the aggregated states ``[N, obs_dim]`` the student was last fitted on.
        actions: the teacher's actions for them ``[N, action_dim]``, in the env's units.
        history: one record per finished iteration (``beta``, ``dataset_size``, ``bc_loss``,
            ``student_score``, ``on_policy_action_mse``, ...).
        summary: ``summary.json``'s content (scores per iteration, teacher score, predict timings).
        path: the saved student (``student.zip`` in ``out_dir``), None without ``out_dir``.
        iteration: the iteration ``model`` comes from (``DistillConfig.keep``).
    """

    model: TD3
    observations: np.ndarray
    actions: np.ndarray
    history: list[dict[str, Any]] = field(default_factory=list)
    summary: dict[str, Any] = field(default_factory=dict)
    path: Path | None = None
    iteration: int = -1


# -- collection -------------------------------------------------------------------------------------------


class _Labeller:
    """The policy that acts while collecting: asks the teacher at every step (its label), and executes the
    teacher's action (plus ``noise`` x half the range, from its own generator ``noise_rng``) with probability
    ``beta``, else the student's."""

    def __init__(
        self,
        teacher: Predictor,
        student: TD3 | None,
        beta: float,
        rng: np.random.Generator,
        env: gym.Env,
        noise: float,
        noise_rng: np.random.Generator,
    ):
        self.teacher, self.student, self.beta, self.rng = teacher, student, beta, rng
        self.noise, self.noise_rng = noise, noise_rng
        space = env.action_space
        self.shape: tuple[int, ...] = tuple(space.shape or ())
        self.low, self.high = space.low, space.high  # type: ignore[attr-defined]
        self.slack = BOUNDS_TOLERANCE * (self.high - self.low)
        self.observations: list[np.ndarray] = []
        self.labels: list[np.ndarray] = []
        self.student_actions: list[np.ndarray] = []

    def predict(
        self, observation: np.ndarray, state: Any = None, episode_start: Any = None, deterministic: bool = False
    ) -> tuple[np.ndarray, Any]:
        label = self._teacher_action(observation, episode_start)
        self.observations.append(np.asarray(observation, dtype=np.float32).copy())
        self.labels.append(label)
        action = label
        if self.noise > 0:  # drawn at every step, executed or not, so the draws do not depend on the coins
            perturbed = label + self.noise * 0.5 * (self.high - self.low) * self.noise_rng.standard_normal(self.shape)
            action = np.clip(perturbed, self.low, self.high).astype(np.float32)
        if self.student is not None:
            student, _ = self.student.predict(observation, deterministic=True)
            student = np.asarray(student, dtype=np.float32).reshape(self.shape)
            self.student_actions.append(student)
            # One coin per step whatever beta is, so the coins of a run do not depend on beta's value.
            if self.rng.random() >= self.beta:
                action = student
        return action, state

    def _teacher_action(self, observation: np.ndarray, episode_start: Any) -> np.ndarray:
        raw, _ = self.teacher.predict(observation, episode_start=episode_start, deterministic=True)
        action = np.asarray(raw, dtype=np.float32)
        if action.size != int(np.prod(self.shape)):
            raise ValueError(
                f"the teacher's predict returned an action of shape {action.shape} for one observation; the env's "
                f"actions have shape {self.shape}: give a teacher for this env's task"
            )
        action = action.reshape(self.shape)
        step = len(self.labels)
        if not np.all(np.isfinite(action)):
            raise ValueError(f"the teacher returned a non-finite action {action} at collected step {step}")
        if np.any(action < self.low - self.slack) or np.any(action > self.high + self.slack):
            raise ValueError(
                f"the teacher's action {action} at collected step {step} is outside the env's action bounds "
                f"[{self.low}, {self.high}]; a student cannot imitate it (clip the teacher's actions, or give the "
                "env whose bounds the teacher plans in)"
            )
        return np.clip(action, self.low, self.high)


def _reseed_teacher(teacher: Any, seed: int) -> None:
    """Restart an ``MPCPolicy`` teacher's sampling from ``seed``, so an episode's labels depend on the episode's
    seed only, not on what the teacher did before (a resumed run repeats an uninterrupted one). Other
    teachers are left alone (an SB3 algorithm's ``set_random_seed`` would reseed the global generators)."""
    if isinstance(teacher, MPCPolicy):
        teacher.set_random_seed(seed)


def _score(episode: Any) -> float:
    """The env's normalised score where it reports one, else the return."""
    return float(episode.metadata.get("score", float(np.sum(episode.rewards))))


def _collect(
    teacher: Predictor,
    student: TD3 | None,
    env: gym.Env,
    config: DistillConfig,
    iteration: int,
    n_episodes: int,
    bar: Any,
) -> dict[str, Any]:
    """The labelled states of ``n_episodes`` episodes of ``iteration`` and their scores."""
    beta = config.beta(iteration)
    parts: dict[str, list[Any]] = {"observations": [], "actions": [], "student_actions": [], "episode": []}
    scores = []
    for j in range(n_episodes):
        seed = config.episode_seed(iteration, j)
        coins = np.random.default_rng([config.seed, iteration, j])
        noise = np.random.default_rng([config.seed, iteration, j, 1])
        clean = iteration == 0 and j < config.clean_bc_episodes
        labeller = _Labeller(teacher, student, beta, coins, env, 0.0 if clean else config.teacher_noise, noise)
        _reseed_teacher(teacher, seed)
        acting = env
        if iteration > 0 and config.collect_steps is not None:
            acting = gym.wrappers.TimeLimit(env, max_episode_steps=config.collect_steps)
        episode = record_episode(_Counting(labeller, bar), acting, seed, deterministic=True)
        visited = episode.observations[:-1]
        if len(labeller.observations) != len(visited):  # record_episode asks once per step
            raise RuntimeError("the collected episode and its labels differ in length")
        parts["observations"].append(np.stack(labeller.observations))
        parts["actions"].append(np.stack(labeller.labels))
        if labeller.student_actions:
            parts["student_actions"].append(np.stack(labeller.student_actions))
        parts["episode"].append(np.full(len(visited), j, dtype=np.int64))
        scores.append(_score(episode))
    data = {k: np.concatenate(v) for k, v in parts.items() if v}
    return {"data": data, "scores": scores, "beta": beta}


class _Counting:
    """A predictor that moves a progress bar once per call."""

    def __init__(self, policy: _Labeller, bar: Any):
        self.policy, self.bar = policy, bar

    def predict(
        self, observation: np.ndarray, state: Any = None, episode_start: Any = None, deterministic: bool = False
    ) -> tuple[np.ndarray, Any]:
        result = self.policy.predict(observation, state, episode_start, deterministic)
        if self.bar is not None:
            self.bar.update(1)
        return result


def _evaluate(student: TD3, env: gym.Env, config: DistillConfig) -> list[float]:
    """Scores of the student alone over ``config.eval_episodes`` episodes from the fixed evaluation seeds."""
    return [
        _score(record_episode(student, env, config.eval_seed + k, deterministic=True))
        for k in range(config.eval_episodes)
    ]


# -- the run ----------------------------------------------------------------------------------------------


def _check_env(env: gym.Env) -> tuple[int, int]:
    obs_space, action_space = env.observation_space, env.action_space
    if not isinstance(obs_space, gym.spaces.Box) or len(obs_space.shape) != 1:
        raise ValueError(f"distill needs a flat Box observation space, got {obs_space}")
    if not isinstance(action_space, gym.spaces.Box) or len(action_space.shape) != 1:
        raise ValueError(f"distill needs a flat Box action space, got {action_space}")
    if not (np.all(np.isfinite(action_space.low)) and np.all(np.isfinite(action_space.high))):
        raise ValueError(f"distill needs finite action bounds (the student's tanh spans them), got {action_space}")
    return int(obs_space.shape[0]), int(action_space.shape[0])


def _check_initial(initial: Any, env: gym.Env, obs_dim: int, action_dim: int) -> tuple[np.ndarray, np.ndarray]:
    """``initial`` as float32 ``([N, obs_dim], [N, action_dim])``, or a ``ValueError`` saying what is wrong."""
    if not isinstance(initial, (tuple, list)) or len(initial) != 2:
        raise ValueError("initial must be a pair (observations [N, obs_dim], actions [N, action_dim])")
    obs, actions = (np.asarray(part, dtype=np.float32) for part in initial)
    if obs.ndim != 2 or obs.shape[1] != obs_dim:
        raise ValueError(f"initial observations must have shape [N, {obs_dim}] for this env, got {obs.shape}")
    if actions.ndim != 2 or actions.shape[1] != action_dim:
        raise ValueError(f"initial actions must have shape [N, {action_dim}] for this env, got {actions.shape}")
    if len(obs) != len(actions):
        raise ValueError(f"initial has {len(obs)} observations but {len(actions)} actions; give one action per state")
    if len(obs) == 0:
        raise ValueError("initial holds no states; give the teacher's visited states, or None to collect them")
    for name, part in (("observations", obs), ("actions", actions)):
        bad = ~np.all(np.isfinite(part), axis=1)
        if bad.any():
            raise ValueError(
                f"initial {name} hold NaN or inf in {int(bad.sum())} row(s), first row {int(bad.argmax())}; "
                "drop those states"
            )
    low, high = env.action_space.low, env.action_space.high  # type: ignore[attr-defined]
    slack = BOUNDS_TOLERANCE * (high - low)
    outside = np.any((actions < low - slack) | (actions > high + slack), axis=1)
    if outside.any():
        raise ValueError(
            f"{int(outside.sum())} initial action(s) lie outside the env's action bounds [{low}, {high}] (first: row "
            f"{int(outside.argmax())}, {actions[outside.argmax()]}); the student's tanh cannot reach them"
        )
    return obs, np.clip(actions, low, high)


def _env_record(env: gym.Env) -> dict[str, Any]:
    spec = env.spec
    kwargs = json.loads(json.dumps(dict(spec.kwargs), default=str)) if spec is not None else {}
    return {"id": None if spec is None else spec.id, "kwargs": kwargs}


def _digest(*arrays: np.ndarray) -> str:
    sha = hashlib.sha256()
    for a in arrays:
        sha.update(np.ascontiguousarray(a).tobytes())
    return sha.hexdigest()


def _npz_bytes(data: dict[str, np.ndarray]) -> bytes:
    buffer = io.BytesIO()
    np.savez(buffer, **data)  # type: ignore[arg-type]
    return buffer.getvalue()


def _torch_bytes(obj: Any) -> bytes:
    buffer = io.BytesIO()
    torch.save(obj, buffer)
    return buffer.getvalue()


def _model_bytes(model: TD3) -> bytes:
    buffer = io.BytesIO()
    model.save(buffer)
    return buffer.getvalue()


def distill(
    teacher: Predictor,
    env: gym.Env,
    config: DistillConfig | None = None,
    out_dir: str | Path | None = None,
    initial: tuple[np.ndarray, np.ndarray] | None = None,
    progress: bool = True,
) -> DistillResult:
    """Distil ``teacher`` into an SB3 ``TD3`` actor: behaviour cloning, then ``config.iterations`` of DAgger.

    Iteration 0 fits the student to ``initial`` or, without it, to ``config.bc_episodes`` episodes the
    teacher drives alone. Each later iteration ``i`` runs ``config.episodes_per_iteration`` episodes in
    ``env`` where each step executes the teacher's action with probability ``config.beta(i)`` and the
    current student's otherwise, has the teacher label every visited state, adds the labels to all earlier
    ones and fits the (warm-started) student again. After every fit the student alone plays
    ``config.eval_episodes`` episodes for its score.

    Args:
        teacher: anything with SB3's ``predict(obs, state, episode_start, deterministic)`` returning actions in
            ``env``'s units; called once per step, in order, with ``episode_start`` true at an episode's first
            step. An ``MPCPolicy`` is reseeded per episode (``DistillConfig.seed``).
        env: the environment the student acts in (a flat Box observation, a bounded Box action space).
        config: the schedule and the student; default ``DistillConfig()``.
        out_dir: folder for a resumable run: ``iterations/NNN/`` holds each finished iteration's labelled
            states (``data.npz``), the student after it (``student.zip``, loadable with ``TD3.load``) and its
            training state; ``progress.json`` the finished iterations (a rerun with the same config continues
            after the last one, a killed iteration is redone; another config is refused); ``student.zip`` the
            latest student; ``summary.json`` the scores and timings; ``tensorboard/`` the curves.
        initial: the teacher's own visited states for the first fit: ``(observations [N, obs_dim], actions
            [N, action_dim])`` in env units (e.g. an MPC agent's episodes), instead of collecting BC episodes.
        progress: a tqdm bar over the labelled steps.

    Returns:
        The student, the aggregated data, each iteration's record and the summary.

    Raises:
        ValueError: bad ``initial`` (shapes, NaN, out-of-bounds actions), a teacher whose action has the wrong
            shape, is NaN or leaves the env's bounds, or ``out_dir`` holds a run with another config.
    """
    config = DistillConfig() if config is None else config
    obs_dim, action_dim = _check_env(env)
    initial_data = None if initial is None else _check_initial(initial, env, obs_dim, action_dim)
    if initial_data is None and config.bc_episodes < 1:
        raise ValueError("DistillConfig.bc_episodes must be >= 1 where no initial data are given")

    folder = None if out_dir is None else RunFolder(out_dir, "distillation")
    record = {
        "config": config.to_dict(),
        "env": _env_record(env),
        "obs_dim": obs_dim,
        "action_dim": action_dim,
        "initial": None if initial_data is None else {"states": len(initial_data[0]), "sha256": _digest(*initial_data)},
    }
    model = build_student(env, config.hidden_sizes, config.seed)
    student = Student(model, config.learning_rate)
    datasets: list[dict[str, np.ndarray]] = []
    history: list[dict[str, Any]] = []
    summary: dict[str, Any] = {}
    writer = bar = None
    with contextlib.ExitStack() as stack:
        if folder is not None:
            stack.enter_context(folder.lock())  # held for the whole run: one process per folder
            done = folder.read_json(PROGRESS_FILE, default={"iterations": []})["iterations"]
            folder.claim(record, has_results=bool(done), results=f"{len(done)} finished iteration(s)")
            history = _resume(folder, done, student, datasets)
            summary = folder.read_json(SUMMARY_FILE, default={})
            from torch.utils.tensorboard import SummaryWriter

            writer = stack.enter_context(contextlib.closing(SummaryWriter(str(folder.path("tensorboard")))))
        if progress and len(history) < config.iterations + 1:
            bar = stack.enter_context(_progress_bar(env, config, initial_data is not None, datasets))
        actor_states: dict[int, dict[str, torch.Tensor]] = {}
        for iteration in range(len(history), config.iterations + 1):
            row = _iteration(iteration, teacher, env, config, student, initial_data, datasets, history, writer, bar)
            history.append(row)
            actor_states[iteration] = {k: v.detach().clone() for k, v in model.actor.state_dict().items()}
            if folder is not None:
                _commit(folder, iteration, datasets[-1], student, history)
            summary = _summary(history, config)
            if folder is not None:
                folder.write_json(SUMMARY_FILE, summary)
        selected = _selected(history, config)
        if selected != len(history) - 1:  # an earlier iteration's student is returned
            model = _student_of(selected, actor_states, folder, env, config)
        # From the records, not the file: a kill between the last commit and its summary leaves the file behind.
        timings = summary.get("predict_timings")
        summary = _summary(history, config)
        if timings is None:  # else measured by the run that finished (a rerun of a finished folder asks no teacher)
            timings = _timings(model, teacher, datasets[-1], config)
        if timings is not None:
            summary["predict_timings"] = timings
        path = None
        if folder is not None:
            folder.write_json(SUMMARY_FILE, summary)
            path = folder.path(STUDENT_FILE)
            atomic_write_bytes(path, _model_bytes(model))
    observations = np.concatenate([d["observations"] for d in datasets])
    actions = np.concatenate([d["actions"] for d in datasets])
    return DistillResult(model, observations, actions, history, summary, path, selected)


def _progress_bar(env: gym.Env, config: DistillConfig, has_initial: bool, datasets: list[dict[str, np.ndarray]]) -> Any:
    """A tqdm bar over the steps the teacher labels, advanced past the finished iterations' (a resumed run)."""
    from tqdm.auto import tqdm

    steps = getattr(env.unwrapped, "max_episode_steps", None)
    total = None
    if steps is not None:
        dagger_steps = steps if config.collect_steps is None else min(steps, config.collect_steps)
        bc_steps = 0 if has_initial else config.bc_episodes * steps
        total = bc_steps + config.iterations * config.episodes_per_iteration * dagger_steps
    bar = tqdm(total=total, desc="distill", unit="step", mininterval=2)
    if steps is not None:
        bar.update(sum(len(d["observations"]) for d in datasets[1 if has_initial else 0 :]))
    return bar


def _student_of(
    iteration: int,
    actor_states: dict[int, dict[str, torch.Tensor]],
    folder: RunFolder | None,
    env: gym.Env,
    config: DistillConfig,
) -> TD3:
    """The student after ``iteration``: from this run's copies of its actor, or (finished before a resume)
    from its saved ``student.zip``."""
    if iteration not in actor_states:
        assert folder is not None, "an iteration this run did not finish was saved by an earlier one"
        from stable_baselines3 import TD3

        saved = TD3.load(_iteration_dir(folder, iteration) / STUDENT_FILE, device="cpu")
        actor_states[iteration] = saved.actor.state_dict()
    model = build_student(env, config.hidden_sizes, config.seed)
    model.actor.load_state_dict(actor_states[iteration])
    model.actor_target.load_state_dict(actor_states[iteration])
    return model


def _timings(
    student: TD3, teacher: Predictor, last: dict[str, np.ndarray], config: DistillConfig
) -> dict[str, float] | None:
    """``time_predict`` of student and teacher on the first states of the last collected episode (where the
    teacher's warm start is an episode's), or None where there are too few or none are asked for."""
    if config.timing_observations == 0:
        return None
    if "episode" in last:
        last = {k: v[last["episode"] == last["episode"].max()] for k, v in last.items()}
    observations = last["observations"][: config.timing_observations + 1]
    if len(observations) < 2:
        return None
    return time_predict(student, teacher, observations).to_dict()


def _iteration(
    iteration: int,
    teacher: Predictor,
    env: gym.Env,
    config: DistillConfig,
    student: Student,
    initial: tuple[np.ndarray, np.ndarray] | None,
    datasets: list[dict[str, np.ndarray]],
    history: list[dict[str, Any]],
    writer: Any,
    bar: Any,
) -> dict[str, Any]:
    """Collect (or take ``initial``), aggregate, fit and evaluate one iteration; appends to ``datasets``."""
    started = time.perf_counter()
    row: dict[str, Any] = {"iteration": iteration, "beta": config.beta(iteration)}
    if iteration == 0 and initial is not None:
        datasets.append({"observations": initial[0], "actions": initial[1]})
        row["collected_scores"] = []
    else:
        n = config.bc_episodes if iteration == 0 else config.episodes_per_iteration
        collected = _collect(teacher, None if iteration == 0 else student.model, env, config, iteration, n, bar)
        data = collected["data"]
        datasets.append(data)
        row["collected_scores"] = collected["scores"]
        if "student_actions" in data:
            # DAgger's own measure: how far the student's actions were from the teacher's on the student's states.
            error = (student.scale(data["student_actions"]) - student.scale(data["actions"])) ** 2
            row["on_policy_action_mse"] = float(error.mean())
    observations = np.concatenate([d["observations"] for d in datasets])
    actions = np.concatenate([d["actions"] for d in datasets])
    step = sum(int(r["updates"]) for r in history)
    warm = copy.deepcopy(student.state()) if student.fitted else None
    best: tuple[float, int, float, list[float], dict[str, Any]] | None = None
    candidate_scores = []
    for k in range(config.candidates):
        if k > 0:  # a fresh network; candidate 0 is the warm-started one (at iteration 0, SB3's own init)
            if warm is not None:
                student.load_state(warm)
            student.reinit(derive_seed(config.seed, iteration, k, 1))
        loss, updates = student.fit(observations, actions, config, iteration, writer if k == 0 else None, step, k)
        scores = _evaluate(student.model, env, config)
        mean = float(np.mean(scores)) if scores else -math.inf
        candidate_scores.append(mean if scores else None)
        if best is None or mean > best[0]:
            best = (mean, k, loss, scores, copy.deepcopy(student.state()) if config.candidates > 1 else {})
    assert best is not None
    _, chosen, loss, scores, state = best
    if config.candidates > 1:
        student.load_state(state)
    row["candidate"], row["candidate_scores"] = chosen, candidate_scores
    row.update(
        labelled_states=len(datasets[-1]["observations"]),
        dataset_size=len(observations),
        bc_loss=loss,
        updates=updates,
        student_scores=scores,
        student_score=float(np.mean(scores)) if scores else None,
        wall_s=time.perf_counter() - started,
    )
    if writer is not None:
        for key in ("bc_loss", "student_score", "on_policy_action_mse", "beta", "dataset_size"):
            if row.get(key) is not None:
                writer.add_scalar(f"distill/{key}", row[key], iteration)
        if row["collected_scores"]:
            writer.add_scalar("distill/collected_score", float(np.mean(row["collected_scores"])), iteration)
        writer.flush()
    if bar is not None:
        bar.set_postfix(iteration=iteration, student=f"{row['student_score'] or float('nan'):.1f}")
    return row


def _iteration_dir(folder: RunFolder, iteration: int) -> Path:
    return folder.path(ITERATIONS_DIR, f"{iteration:03d}")


def _commit(
    folder: RunFolder, iteration: int, data: dict[str, np.ndarray], student: Student, history: list[dict[str, Any]]
) -> None:
    """Write one finished iteration; ``progress.json`` last, so a kill before it redoes the iteration."""
    where = _iteration_dir(folder, iteration)
    atomic_write_bytes(where / "data.npz", _npz_bytes(data))
    atomic_write_bytes(where / "student_state.pt", _torch_bytes(student.state()))
    atomic_write_bytes(where / STUDENT_FILE, _model_bytes(student.model))
    folder.write_json(PROGRESS_FILE, {"iterations": history})


def _resume(
    folder: RunFolder, done: list[dict[str, Any]], student: Student, datasets: list[dict[str, np.ndarray]]
) -> list[dict[str, Any]]:
    """Load the finished iterations' data and the student after the last of them; returns their records."""
    for row in done:
        path = _iteration_dir(folder, int(row["iteration"])) / "data.npz"
        if not path.is_file():
            raise folder.missing(path)
        try:
            with np.load(path) as stored:
                datasets.append({k: stored[k] for k in stored.files})
        except (OSError, ValueError) as error:
            raise folder.corrupt(path, error) from None
    if done:
        path = _iteration_dir(folder, int(done[-1]["iteration"])) / "student_state.pt"
        if not path.is_file():
            raise folder.missing(path)
        try:
            state = torch.load(path, weights_only=True)
        except Exception as error:  # torch raises many types for a truncated or foreign file
            raise folder.corrupt(path, error) from None
        student.load_state(state)
    return list(done)


def _selected(history: list[dict[str, Any]], config: DistillConfig) -> int:
    """The iteration whose student is returned: the best-scoring (the later of equals) or the last."""
    if config.keep == "last" or config.eval_episodes == 0:
        return len(history) - 1
    scores = [row["student_score"] for row in history]
    return max(range(len(scores)), key=lambda i: (scores[i], i))


def _summary(history: list[dict[str, Any]], config: DistillConfig) -> dict[str, Any]:
    summary: dict[str, Any] = {
        "iterations": len(history),
        "finished": len(history) == config.iterations + 1,
        "student_score": [row["student_score"] for row in history],
        "beta": [row["beta"] for row in history],
        "dataset_size": [row["dataset_size"] for row in history],
        "bc_loss": [row["bc_loss"] for row in history],
        "on_policy_action_mse": [row.get("on_policy_action_mse") for row in history],
    }
    if history:
        selected = _selected(history, config)
        summary["selected_iteration"] = selected
        summary["selected_student_score"] = history[selected]["student_score"]
    # Iteration 0's collected episodes (where it collected) are the teacher acting alone: its score, for free
    # (with teacher_noise, the noisy teacher's after the first clean_bc_episodes).
    if history and history[0]["collected_scores"]:
        summary["teacher_scores"] = history[0]["collected_scores"]
        summary["teacher_score"] = float(np.mean(history[0]["collected_scores"]))
        summary["teacher_noise"] = config.teacher_noise
        if config.clean_bc_episodes:
            summary["clean_bc_episodes"] = config.clean_bc_episodes
    return summary
