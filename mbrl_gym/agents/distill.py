"""Distil a planner into a fast SB3 policy: behaviour cloning of its actions, then DAgger.

Notes 3.4 ("Distillation"): the planner's decisions on the states it visits are a dataset; a policy
network fitted to them by behaviour cloning acts without planning. A cloned policy drifts off the
teacher's states, where it was never taught, so DAgger lets the student (mixed with the teacher, with
a probability ``beta`` that decays) act, has the teacher label every state the student visited, adds
those labels to the data and fits the student again. ``DistillConfig.teacher_noise`` is the other
remedy (DART): the teacher's executed actions are perturbed, its labels are not, so its data already
hold the states next to its own path and the actions that lead back to it.

The student is the actor of an SB3 ``TD3`` (a deterministic MLP squashed by tanh to [-1, 1], which
``predict`` maps to the env's bounds), so ``TD3.load(path).predict(obs, deterministic=True)`` runs it
with no planner and no mbrl_gym code. TD3 is the SB3 class whose policy is exactly a deterministic
actor; SAC or PPO would carry a Gaussian head that cloning leaves untrained (see ``build_student``).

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
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import gymnasium as gym
import numpy as np
import torch
from torch import nn

from mbrl_gym.common.config import JsonConfig
from mbrl_gym.common.io import atomic_write_bytes
from mbrl_gym.common.run_folder import RunFolder
from mbrl_gym.data.rollout import Predictor, record_episode
from mbrl_gym.data.wrappers import derive_seed
from mbrl_gym.models.ensemble import Standardizer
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


@dataclass(frozen=True)
class DistillConfig(JsonConfig):
    """How a teacher is distilled (defaults sized for cartpole-swingup at a 0.01 s control step).

    The cost of a run is the teacher's: every collected step is one teacher ``predict``, about 0.15 s
    for the Table 1 cartpole planner on a learned model (0.2-0.25 s on a busy 2-core machine), so a
    1000-step episode is ~2.5-4 min. The defaults label 2800 states, ~10-13 min: 2 whole teacher episodes
    (swing-up and balance) for the first fit, then 2 DAgger iterations of one 4 s episode; fitting and
    scoring 4 candidates per iteration add ~5 min. Measured on cartpole-swingup with a learned-model MPC
    teacher (docs in the fields below): a student's score depends more on its seed than on anything else
    (the students are bimodal, teacher-level or failing), so candidates are ranked in the env; the DAgger
    iterations of three runs (4 whole episodes; 10 of 4 s; 2 of 4 s) scored below the BC student they started
    from (the teacher's labels on the students' states were 41-58% saturated at the bounds, against 6% on its
    own, and uncorrelated with the students' actions: the learned model is off its data there), so
    the defaults spend little teacher time on them, and ``keep="best"`` returns the BC student where they
    do not help.

    Attributes:
        iterations: DAgger iterations after the first (behaviour-cloning) fit; 0 is plain BC.
        bc_episodes: teacher-driven episodes labelled for the first fit (iteration 0) where ``distill``
            gets no ``initial`` data.
        episodes_per_iteration: episodes collected (and labelled by the teacher) per DAgger iteration.
        epochs: passes over the aggregated data per fit. The student is warm-started from the previous
            iteration's, so later fits refine; the updates per fit grow with the data (a fixed count would
            leave the later, larger datasets underfitted). 200: the best of 4 BC students scored 764 at 100
            epochs and 861 at 200 on the same states (the training MSE plateaus near 0.025-0.04, the CEM's own
            jitter); ~25 s per fit of 2000 states on one core.
        batch_size: states per gradient step.
        learning_rate: Adam's step size, kept across iterations (as is Adam's state).
        hidden_sizes: the student MLP's hidden layer widths (ReLU, SB3's TD3 actor); 256 x 256 predicts in
            well under a millisecond.
        beta0: probability that the teacher's action is executed at a step of DAgger iteration 1, mixed per
            step (the classic beta * teacher + (1 - beta) * student); iteration 0 is the teacher alone
            (beta = 1). Half teacher at first keeps the first student's episodes near the swing-up the
            teacher does, where labels matter most, while half the decisions already expose the student's
            own drift.
        beta_decay: beta of iteration i >= 1 is ``beta0 * beta_decay ** (i - 1)`` (0.5: 0.5, 0.25, 0.125,
            ...), so the last iterations label nearly pure student trajectories (the states the distilled
            policy will meet).
        collect_steps: at most this many steps per DAgger episode (None: the env's whole episode; the BC
            episodes always run whole). On cartpole the students' errors are in the swing-up (they swung up 2-3 s
            later than the teacher, then balanced), so 4 s episodes spend the teacher's time where the
            corrections are. Their ``collected_scores`` cover those steps only.
        eval_episodes: student-only episodes after each fit, for the student's score per iteration (no
            teacher in them, so they cost only simulation, ~3 s each on cartpole). 5: one student's scores
            differed by up to 540 points between reset seeds in the first run, and ``keep="best"`` ranks by them.
        eval_seed: reset seed of the first evaluation episode (then ``eval_seed + 1``, ...), the same at
            every iteration so the scores compare.
        candidates: students fitted per iteration, the one with the best score kept (training goes on from it):
            candidate 0 continues from the previous iteration's, the others start from fresh weights. Fitting
            and scoring cost no teacher time. 4: cartpole's BC students on the same 2000 teacher states scored
            182 to 861 (means of 5 episodes) from student seed and epochs alone, each either teacher-level on
            nearly every episode or failing on nearly every one; the best of 4 was 764 at 100 epochs, 861 at 200.
            The ranking fits the evaluation seeds too: a run's kept student scored 825 on them and 506 on three
            other reset seeds (cartpole's swing-up outcome turns on tiny initial differences); more
            ``eval_episodes`` make it less so, at ~3 s each.
        keep: which iteration's student ``distill`` returns and saves as ``student.zip``: ``"best"``, the highest
            ``student_score`` (the later of equals), as DAgger's guarantee is for the best policy of the
            sequence, not the last (cartpole's students swing between iterations by hundreds of points);
            ``"last"``, the last. Training always continues from the last. Without ``eval_episodes``: the last.
        timing_observations: observations (the last collected episode's first ones) on which the student's
            and the teacher's ``predict`` are timed at the end; 0 skips the timing.
        teacher_noise: standard deviation of Gaussian noise added to the teacher's action wherever it is the one
            executed (every step of the BC episodes after ``clean_bc_episodes``, the ``beta`` share of DAgger's),
            in units of half the action range (the student's [-1, 1] scale), clipped to the bounds; the label stays
            the teacher's clean action (DART, Laskey et al. 2017). 0 (the default) executes the teacher's actions
            as they are. With noise the collected episodes' scores (``teacher_scores`` in the summary) are the
            noisy teacher's, not the teacher's.
        clean_bc_episodes: the first this-many BC episodes execute the teacher's actions without
            ``teacher_noise`` (the rest of ``bc_episodes`` carry it), so the first fit sees both the states the
            teacher itself visits and the perturbed states it recovers from. Measured on cartpole-swingup (the
            same teacher's labels, 4 student candidates, 10 held-out episodes): 2 clean episodes alone and 4 noisy
            ones alone each left students that failed 3 of 10 episodes (means 655 and 665), the 2 clean and the
            4 noisy together 827 and 828 (two student seeds, no episode below 822); but a run of 2 clean and 4
            other noisy episodes failed (363), and one of 10 episodes, 4 clean (``bc_episodes=10,
            clean_bc_episodes=4, teacher_noise=0.3, iterations=0``), scored 1.02x its teacher: the setting to
            start from on a new task. 0 (the default): all noisy.
        seed: seeds the student's initial weights, its minibatches, the beta coin flips, the teacher noise, the
            collection episodes' reset seeds (``seed + 1000 * iteration + episode``) and an ``MPCPolicy``
            teacher's sampling per episode.
    """

    iterations: int = 2
    bc_episodes: int = 2
    episodes_per_iteration: int = 1
    epochs: int = 200
    batch_size: int = 256
    learning_rate: float = 1e-3
    hidden_sizes: tuple[int, ...] = (256, 256)
    beta0: float = 0.5
    beta_decay: float = 0.5
    collect_steps: int | None = 400
    eval_episodes: int = 5
    eval_seed: int = 10_000
    timing_observations: int = 100
    candidates: int = 4
    keep: Literal["best", "last"] = "best"
    teacher_noise: float = 0.0
    clean_bc_episodes: int = 0
    seed: int = 0

    def _validate(self) -> None:
        name = type(self).__name__
        if self.teacher_noise < 0:
            raise ValueError(f"{name}.teacher_noise must be >= 0 (a standard deviation), got {self.teacher_noise}")
        for counted in ("iterations", "eval_episodes", "timing_observations", "bc_episodes", "clean_bc_episodes"):
            if getattr(self, counted) < 0:
                raise ValueError(f"{name}.{counted} must be >= 0, got {getattr(self, counted)}")
        if self.clean_bc_episodes > 0 and self.teacher_noise == 0:
            raise ValueError(
                f"{name}.clean_bc_episodes = {self.clean_bc_episodes} needs teacher_noise > 0 (without noise every "
                "episode is clean): set teacher_noise, or leave clean_bc_episodes at 0"
            )
        if self.clean_bc_episodes > self.bc_episodes:
            raise ValueError(
                f"{name}.clean_bc_episodes = {self.clean_bc_episodes} is more than bc_episodes = {self.bc_episodes}: "
                "it counts the first BC episodes that run without the teacher noise"
            )
        if self.collect_steps is not None and self.collect_steps < 1:
            raise ValueError(f"{name}.collect_steps must be >= 1 or None (whole episodes), got {self.collect_steps}")
        if self.candidates > 1 and self.eval_episodes == 0:
            raise ValueError(
                f"{name}.candidates = {self.candidates} needs eval_episodes >= 1 (candidates are ranked by their "
                "score); set candidates = 1 or give evaluation episodes"
            )
        for positive in ("episodes_per_iteration", "epochs", "batch_size", "candidates"):
            if getattr(self, positive) < 1:
                raise ValueError(f"{name}.{positive} must be >= 1, got {getattr(self, positive)}")
        if not self.learning_rate > 0:
            raise ValueError(f"{name}.learning_rate must be > 0, got {self.learning_rate}")
        if any(width < 1 for width in self.hidden_sizes):
            raise ValueError(f"{name}.hidden_sizes must be positive layer widths, got {self.hidden_sizes}")
        for probability in ("beta0", "beta_decay"):
            if not 0 <= getattr(self, probability) <= 1:
                raise ValueError(f"{name}.{probability} must be in [0, 1], got {getattr(self, probability)}")
        if self.seed < 0 or self.eval_seed < 0:
            raise ValueError(f"{name}.seed and {name}.eval_seed must be >= 0 (reset seeds), got {self.seed}")

    def to_dict(self) -> dict[str, Any]:
        """The fields as a dict; ``teacher_noise`` and ``clean_bc_episodes`` only where they are not 0 (they came
        later), so the folders of runs made before them still resume."""
        fields = super().to_dict()
        for later in ("teacher_noise", "clean_bc_episodes"):
            if fields[later] == 0:
                del fields[later]
        return fields

    def beta(self, iteration: int) -> float:
        """Probability that the teacher's action is executed at a step of ``iteration`` (0: BC, the teacher)."""
        return 1.0 if iteration == 0 else self.beta0 * self.beta_decay ** (iteration - 1)

    def episode_seed(self, iteration: int, episode: int) -> int:
        """The reset seed of collection episode ``episode`` of ``iteration``."""
        return self.seed + 1000 * iteration + episode


@dataclass
class PredictTimings:
    """Median wall time of one ``predict`` call (one observation per call, as an env loop makes them).

    Attributes:
        student_s: the student's median, seconds per call.
        teacher_s: the teacher's median, seconds per call.
        calls: timed calls of each (after one untimed warm-up call).
    """

    student_s: float
    teacher_s: float
    calls: int

    @property
    def speedup(self) -> float:
        """How many times faster the student's ``predict`` is than the teacher's."""
        return self.teacher_s / self.student_s if self.student_s > 0 else math.inf

    def to_dict(self) -> dict[str, float]:
        return {
            "student_s": self.student_s,
            "teacher_s": self.teacher_s,
            "speedup": self.speedup,
            "calls": self.calls,
        }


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


# -- the student ------------------------------------------------------------------------------------------


def build_student(env: gym.Env, hidden_sizes: Sequence[int], seed: int) -> TD3:
    """A CPU ``TD3("MlpPolicy", env)`` whose actor has ``hidden_sizes``, with weights drawn from ``seed``.

    TD3's actor is deterministic and ends in tanh; SB3 maps its [-1, 1] output to the env's bounds
    (``unscale_action``: ``low + (a + 1) / 2 * (high - low)``), so cloning fits it to the teacher's actions
    scaled the other way. Torch's global generator is left as it was.
    """
    from stable_baselines3 import TD3

    # TD3(seed=...) would reseed Python's, NumPy's and torch's global generators; seed only the init here.
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return TD3("MlpPolicy", env, policy_kwargs={"net_arch": list(hidden_sizes)}, device="cpu", verbose=0)


class _Student:
    """The actor being trained: SB3's actor MLP on standardised observations, its optimizer and statistics.

    The MLP is trained on ``(obs - mean) / std`` (cartpole's velocities are ~10x its cosines); the
    standardisation is folded into the first layer of the SB3 actor on export, so the saved policy is a
    plain ``MlpPolicy`` that needs no wrapper to load. The statistics are fitted once, on the first
    fit's data (the teacher's states), and kept, so a warm-started network keeps the inputs it learned.
    """

    def __init__(self, model: TD3, learning_rate: float):
        self.model = model
        self.net: nn.Sequential = copy.deepcopy(model.actor.mu)
        obs_dim = int(model.observation_space.shape[0])  # type: ignore[index]
        self.standardizer = Standardizer(obs_dim)
        self.fitted = False
        self.learning_rate = learning_rate
        self.optimizer = torch.optim.Adam(self.net.parameters(), lr=learning_rate)
        space = model.action_space
        self.low = torch.as_tensor(space.low, dtype=torch.float32)  # type: ignore[attr-defined]
        self.high = torch.as_tensor(space.high, dtype=torch.float32)  # type: ignore[attr-defined]

    def reinit(self, seed: int) -> None:
        """Fresh weights drawn from ``seed`` (PyTorch's default init, as SB3 builds) and a fresh optimizer; the
        standardisation is kept. Torch's global generator is left as it was."""
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            for layer in self.net.modules():
                if isinstance(layer, nn.Linear):
                    layer.reset_parameters()
        self.optimizer = torch.optim.Adam(self.net.parameters(), lr=self.learning_rate)

    def scale(self, actions: np.ndarray) -> torch.Tensor:
        """Env-unit actions as the actor's [-1, 1] outputs (SB3's ``scale_action``)."""
        a = torch.as_tensor(actions, dtype=torch.float32)
        return 2.0 * (a - self.low) / (self.high - self.low) - 1.0

    def fit(
        self,
        obs: np.ndarray,
        actions: np.ndarray,
        config: DistillConfig,
        iteration: int,
        writer: Any,
        step: int,
        candidate: int = 0,
    ) -> tuple[float, int]:
        """``config.epochs`` passes of MSE to the scaled ``actions``; returns the last epoch's mean loss and the
        updates made. Minibatches come from a generator seeded by (seed, iteration, candidate), so a redone
        iteration repeats its fit exactly."""
        x = torch.as_tensor(obs, dtype=torch.float32)
        y = self.scale(actions)
        if not self.fitted:
            self.standardizer.fit(x)
            self.fitted = True
        x = self.standardizer.normalize(x)
        generator = torch.Generator().manual_seed(derive_seed(config.seed, iteration, candidate, 0))
        self.net.train()
        updates, epoch_loss = 0, float("nan")
        for _ in range(config.epochs):
            order = torch.randperm(len(x), generator=generator)
            total = 0.0
            for batch in order.split(config.batch_size):
                loss = torch.mean((self.net(x[batch]) - y[batch]) ** 2)
                self.optimizer.zero_grad(set_to_none=True)
                loss.backward()
                self.optimizer.step()
                total += float(loss.detach()) * len(batch)
                updates += 1
            epoch_loss = total / len(x)
            if writer is not None:
                writer.add_scalar("distill/bc_loss", epoch_loss, step + updates)
        if not math.isfinite(epoch_loss):
            raise RuntimeError(
                f"the behaviour-cloning loss became {epoch_loss} in iteration {iteration}; lower "
                f"DistillConfig.learning_rate (now {config.learning_rate})"
            )
        self.export()
        return epoch_loss, updates

    def export(self) -> None:
        """Write the trained network into the SB3 actor (and its target), the standardisation folded in:
        ``W ((x - m) / s) + b = (W / s) x + (b - (W / s) m)``."""
        state = {k: v.detach().clone() for k, v in self.net.state_dict().items()}
        first = next(k for k in state if k.endswith("weight"))
        bias = first[: -len("weight")] + "bias"
        weight = state[first] / self.standardizer.std
        state[bias] = state[bias] - weight @ self.standardizer.mean
        state[first] = weight
        self.model.actor.mu.load_state_dict(state)
        self.model.actor_target.load_state_dict(self.model.actor.state_dict())

    def state(self) -> dict[str, Any]:
        return {
            "net": self.net.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "standardizer": self.standardizer.state_dict(),
            "fitted": self.fitted,
        }

    def load_state(self, state: dict[str, Any]) -> None:
        self.net.load_state_dict(state["net"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.standardizer.load_state_dict(state["standardizer"])
        self.fitted = bool(state["fitted"])
        self.export()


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


# -- timing -----------------------------------------------------------------------------------------------


def time_predict(student: Predictor, teacher: Predictor, observations: np.ndarray) -> PredictTimings:
    """Median wall time of ``predict`` for ``student`` and ``teacher`` on the same observations, one per call.

    Args:
        student, teacher: anything with SB3's ``predict``.
        observations: ``[N, obs_dim]``, in the order of an episode: the teacher is called along them with
            ``episode_start`` at the first, so a planner warm-starts as it does in an env loop. The first call
            of each is a warm-up and not timed, so ``N >= 2``.
    """
    obs = np.asarray(observations, dtype=np.float32)
    if obs.ndim != 2 or len(obs) < 2:
        raise ValueError(f"time_predict needs observations [N >= 2, obs_dim], got shape {obs.shape}")

    def median_call(policy: Predictor, with_starts: bool) -> float:
        times = []
        for i, o in enumerate(obs):
            started = time.perf_counter()
            if with_starts:
                policy.predict(o, episode_start=np.array([i == 0]), deterministic=True)
            else:
                policy.predict(o, deterministic=True)
            elapsed = time.perf_counter() - started
            if i > 0:
                times.append(elapsed)
        return float(np.median(times))

    return PredictTimings(median_call(student, False), median_call(teacher, True), len(obs) - 1)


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
    student = _Student(model, config.learning_rate)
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
    student: _Student,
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
    folder: RunFolder, iteration: int, data: dict[str, np.ndarray], student: _Student, history: list[dict[str, Any]]
) -> None:
    """Write one finished iteration; ``progress.json`` last, so a kill before it redoes the iteration."""
    where = _iteration_dir(folder, iteration)
    atomic_write_bytes(where / "data.npz", _npz_bytes(data))
    atomic_write_bytes(where / "student_state.pt", _torch_bytes(student.state()))
    atomic_write_bytes(where / STUDENT_FILE, _model_bytes(student.model))
    folder.write_json(PROGRESS_FILE, {"iterations": history})


def _resume(
    folder: RunFolder, done: list[dict[str, Any]], student: _Student, datasets: list[dict[str, np.ndarray]]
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
