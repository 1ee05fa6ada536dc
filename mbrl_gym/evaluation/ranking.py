"""Does a model rank the planner's candidate plans as the simulator does?

A planner only needs its model to order plans correctly: argmax MPC executes the plan the model
scores highest, so a model with a small open-loop error can still plan badly when its small errors
reorder the candidates, and the paper finds MSE a poor predictor of reward. This check asks the
planner's own question at states of a dataset: the planner's candidates are scored by the model
(as the planner scores them) and by the simulator restored to the recorded state (the return the
plan really earns over the horizon), and the two orderings are compared. It costs seconds per state
where an evaluation episode costs minutes.

::

    from mbrl_gym.data import load_episodes
    from mbrl_gym.evaluation.ranking import rank_plans
    from mbrl_gym.planning import LearnedDynamics, planner_preset

    model = LearnedDynamics.from_checkpoint("runs/models/walker-walk-det")
    report = rank_plans(model, load_episodes("runs/collect/walker-walk-sac-seed0").split()[1],
                        planner_preset("walker-walk"), n_states=50)
    print(report.summary["spearman"]["median"], report.summary["regret"]["median"])
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from mbrl_gym.common.stats import percentiles
from mbrl_gym.data.episode import Episode
from mbrl_gym.data.loader import DatasetInfo, EpisodeDataset
from mbrl_gym.data.rollout import record_episode
from mbrl_gym.envs.dmc_env import make_dmc_env
from mbrl_gym.envs.task_spec import env_id, get_task_spec, parse_task_name
from mbrl_gym.planning.cem import CEMPlanner
from mbrl_gym.planning.config import PlannerConfig
from mbrl_gym.planning.dynamics import Dynamics
from mbrl_gym.planning.mpc_policy import MPCPolicy, true_model_policy
from mbrl_gym.planning.simulator import SimulatorDynamics


@dataclass(frozen=True)
class StateRanking:
    """How the model ranked the candidates at one dataset state.

    Attributes:
        episode, step: where the state is in the dataset (episode id, step index).
        spearman: rank correlation of the model's and the simulator's scores of the candidates (1: same
            order; NaN where either gives all candidates the same score).
        regret: ``(best - picked) / (best - mean)`` of the simulator's returns, where picked is the plan the
            model scores highest: 0 when the model picks the best candidate, 1 when its pick is worth a random
            one, above 1 when worse (NaN where all candidates earn the same).
        true_best, true_picked, true_mean: the simulator's mean reward per control step of the best
            candidate, of the model's pick and over all candidates.
        predicted_picked: the model's mean predicted reward per model step of its pick (its promise).
        candidate_mse: normalised MSE of the model's predicted observations (member mean) against the
            simulator's, over the candidates and the horizon's model steps: the model's open-loop error under
            the planner's actions, where the trainer's trajectory MSE is under the data's. Normalised like that
            one, by the variance per observation entry of the model's training data (of the ranked states'
            episodes for a model that does not record it).
        candidate_mse_last: the same at the horizon's last step only.
        true_centre: the simulator's mean reward per control step of the plan the candidates were drawn around
            (with ``around="taken"`` the actions the episode took next; NaN unless the planner keeps its mean
            among the candidates, ``PlannerConfig.keep_mean``).
    """

    episode: int
    step: int
    spearman: float
    regret: float
    true_best: float
    true_picked: float
    true_mean: float
    predicted_picked: float
    candidate_mse: float
    candidate_mse_last: float
    true_centre: float


# The plans candidates can be drawn around (``rank_plans(around=...)``).
_CENTRES = ("middle", "taken")

# What the summary summarises: every measure of a state, not where it is.
_MEASURES = tuple(f.name for f in fields(StateRanking) if f.name not in ("episode", "step"))


@dataclass(frozen=True)
class PlanRanking:
    """``rank_plans``' result: one ``StateRanking`` per state and their summary.

    ``summary`` holds, for each measure of ``StateRanking`` (all fields but ``episode`` and ``step``), its
    ``median``, ``mean``, ``p20`` / ``p80``, ``min`` and ``max`` over the states where it is defined, and
    ``n_states``.
    """

    states: list[StateRanking]
    summary: dict[str, Any]

    def to_dict(self) -> dict[str, Any]:
        return {"summary": self.summary, "states": [asdict(s) for s in self.states]}


def spearman(a: np.ndarray, b: np.ndarray) -> float:
    """Spearman's rank correlation of two score vectors, tied scores sharing their mean rank; NaN where
    either is constant."""
    ra, rb = _ranks(np.asarray(a, dtype=np.float64)), _ranks(np.asarray(b, dtype=np.float64))
    ra, rb = ra - ra.mean(), rb - rb.mean()
    denominator = np.sqrt((ra**2).sum() * (rb**2).sum())
    return float((ra * rb).sum() / denominator) if denominator > 0 else float("nan")


def _ranks(x: np.ndarray) -> np.ndarray:
    values, inverse, counts = np.unique(x, return_inverse=True, return_counts=True)
    first = np.concatenate([[0], np.cumsum(counts)[:-1]])
    return (first + (counts - 1) / 2)[inverse]


def rank_plans(
    dynamics: Dynamics,
    dataset: EpisodeDataset,
    config: PlannerConfig,
    n_states: int = 50,
    seed: int = 0,
    task: str | None = None,
    n_threads: int | None = None,
    around: str = "middle",
) -> PlanRanking:
    """Compare a model's ranking of the planner's candidate plans with the simulator's, at dataset states.

    At each of ``n_states`` states drawn uniformly from the dataset's steps, the planner built on
    ``dynamics`` with ``config`` samples its first iteration's ``n_particles`` candidates around a plan:
    the middle of the action bounds (as at an episode's first replan), or the actions the episode took next
    (as a warm-started planner mid-episode holds the plan it has been refining). The model scores them as the
    planner does (``CEMPlanner.score``: member mean, discount, uncertainty penalty); the simulator, restored to the
    recorded state, steps each plan at the data's control step and sums the task's reward over the
    horizon. Both see the same control points, each through its own step's interpolation.

    Args:
        dynamics: the model to check (not bound to an environment: a learned model).
        dataset: episodes that store the simulator state (``Episode.states``; ``mbrl-gym collect``
            records it), e.g. a held-out split.
        config: the planner's settings (Table 1's: ``planner_preset(task)``); its ``reward_options`` are the
            objective both score by (the model must be built with the same, as for planning).
        n_states: states to check.
        seed: seeds the draw of states and the planner's samples.
        task: the task whose simulator and reward to use; default the model's, else the dataset's (a model
            that names its task scores by that task's reward, so the two must agree).
        n_threads: MuJoCo threads of the simulator's rollouts (default the thread policy).
        around: ``"middle"`` or ``"taken"``: the plan the candidates are drawn around. ``"taken"`` is the
            episode's own actions at the plan's control points (the last action past the episode's end),
            interpolated between them as every candidate is. At a planner's states these are what the
            planner did next; at a dataset's, what the agent did.

    Raises:
        ValueError: a bound (simulator) dynamics, an empty dataset or one without states, a dataset of
            another domain, sizes that differ, or an unknown ``around``.
    """
    if around not in _CENTRES:
        raise ValueError(f"around must be one of {list(_CENTRES)}, got {around!r}")
    if dynamics.bound_to_env:
        raise ValueError(
            f"rank_plans checks a model against the simulator; {type(dynamics).__name__} is the simulator itself"
        )
    if isinstance(n_states, bool) or not isinstance(n_states, int) or n_states < 1:
        raise ValueError(f"n_states must be a positive number of states, got {n_states!r}")
    episodes = [ep for ep in dataset if len(ep) > 0]
    if not episodes:
        raise ValueError("the dataset has no steps to start plans from")
    if any(ep.states is None for ep in episodes):
        raise ValueError(
            "the dataset stores no simulator states (Episode.states, infos['state']), so plans cannot be replayed "
            "in the simulator from its steps; datasets from `mbrl-gym collect` record them"
        )
    model_task = getattr(dynamics, "task", None)
    if task is not None and model_task is not None and parse_task_name(task) != parse_task_name(model_task):
        raise ValueError(
            f"the model scores plans by {model_task}'s reward, the simulator would by {task}'s; load the model for "
            f"the task to rank on (LearnedDynamics.from_checkpoint(path, task={task!r}))"
        )
    name = task or model_task or dataset.info.task
    if name is None:
        raise ValueError("neither the model nor the dataset says which task it is; give task=")
    if dataset.info.task is not None and parse_task_name(dataset.info.task)[0] != parse_task_name(name)[0]:
        raise ValueError(
            f"the dataset was recorded on {dataset.info.task}, whose states are not {name}'s; rank on a dataset "
            f"of {parse_task_name(name)[0]} (the walker tasks share their states)"
        )
    control_dt = dataset.info.control_dt
    env = make_dmc_env(name, control_timestep=control_dt)
    try:
        spec = env.spec_task
        if (spec.obs_dim, spec.action_dim) != (dynamics.obs_dim, dynamics.action_dim):
            raise ValueError(
                f"the model takes {dynamics.obs_dim} observations and {dynamics.action_dim} actions; {spec.name} has "
                f"{spec.obs_dim} and {spec.action_dim}"
            )
        if (dataset.info.obs_dim, dataset.info.action_dim) != (spec.obs_dim, spec.action_dim):
            raise ValueError(
                f"the dataset has {dataset.info.obs_dim} observations and {dataset.info.action_dim} actions; "
                f"{spec.name} has {spec.obs_dim} and {spec.action_dim}"
            )
        env.reset(seed=seed)
        simulator = SimulatorDynamics(env, n_threads=n_threads, reward_options=config.reward_options)
        ranker = _Ranker(
            env,
            dynamics,
            simulator,
            CEMPlanner(dynamics, config, seed=seed),
            CEMPlanner(simulator, config.replace(precision="fp32", uncertainty_penalty=0.0), seed=seed),
            _observation_variance(dynamics, episodes),
            around,
            env.control_dt,  # the data's step where the dataset says it, dm_control's default where not
        )
        lengths = np.array([len(ep) for ep in episodes])
        rng = np.random.default_rng(seed)
        flat = rng.choice(int(lengths.sum()), size=n_states, replace=n_states > lengths.sum())
        bounds = np.cumsum(lengths)
        rows = []
        for index in flat:
            which = int(np.searchsorted(bounds, index, side="right"))
            step = int(index - (bounds[which] - lengths[which]))
            rows.append(ranker.rank(episodes[which], step))
    finally:
        env.close()
    return PlanRanking(rows, _summarize(rows))


def planner_episodes(
    dynamics: Dynamics | None,
    config: PlannerConfig,
    task: str | None = None,
    episodes: int = 1,
    time_limit_s: float = 2.0,
    seed: int = 0,
    n_threads: int | None = None,
) -> EpisodeDataset:
    """Episodes of the planner itself, with the simulator state of every step: the states ``rank_plans``
    should be asked about where a dataset's states are not those planning reaches.

    Args:
        dynamics: the learned model the planner plans with (not bound to an environment), or None for the
            true model (the states good plans lead to).
        config: the planner's settings; the environment steps at its replan interval.
        task: the task (default the model's).
        episodes: episodes, environment seeds ``seed, seed + 1, ...`` (each planner seeded with its seed).
        time_limit_s: seconds per episode.
        seed: the first environment seed.
        n_threads: MuJoCo threads of a true-model planner.
    """
    if dynamics is not None and dynamics.bound_to_env:
        raise ValueError(f"{type(dynamics).__name__} is bound to its own environment; pass None for the true model")
    name = task or (getattr(dynamics, "task", None) if dynamics is not None else None)
    if name is None:
        raise ValueError("give the task whose planner episodes to record")
    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"episodes must be a positive number of episodes, got {episodes!r}")
    control_dt = config.replan_interval_s
    if control_dt is None:
        control_dt = (
            dynamics.dt / dynamics.action_substeps if dynamics is not None else get_task_spec(name).default_control_dt
        )
    domain, task_name = parse_task_name(name)
    env = gym.make(env_id(domain, task_name), control_timestep=control_dt, time_limit_s=time_limit_s)
    try:
        recorded = []
        for i in range(episodes):
            if dynamics is None:
                policy = true_model_policy(env, config, seed=seed + i, n_threads=n_threads)
            else:
                policy = MPCPolicy(dynamics, config, control_dt, seed=seed + i)
            episode = record_episode(policy, env, seed + i)
            episode.id = i
            recorded.append(episode)
    finally:
        env.close()
    spec = get_task_spec(name)
    origin = "true" if dynamics is None else "model"
    info = DatasetInfo(
        f"mbrl_gym/{name}-mpc-{origin}",
        None,
        spec.name,
        env_id(domain, task_name),
        spec.obs_dim,
        spec.action_dim,
        control_dt,
        spec.physics_dt,
    )
    return EpisodeDataset(recorded, info)


@dataclass(frozen=True)
class _Ranker:
    """What ranking at one state needs: the environment whose state is restored, the model and the simulator
    with a planner each (the same candidates, each scored its way), and the variance errors are normalised by."""

    env: Any
    dynamics: Dynamics
    simulator: SimulatorDynamics
    model_planner: CEMPlanner
    true_planner: CEMPlanner
    obs_var: np.ndarray
    around: str
    control_dt: float

    def centre(self, episode: Episode, step: int) -> torch.Tensor:
        """The plan ``[K, A]`` the candidates at ``episode``'s step ``step`` are drawn around."""
        planner = self.model_planner
        if self.around == "middle":
            return planner.initial_points()
        times_s = np.arange(planner.grid.n_points) * planner.config.point_dt
        steps = np.minimum(step + np.round(times_s / self.control_dt).astype(int), len(episode.actions) - 1)
        taken = torch.as_tensor(np.asarray(episode.actions)[steps], dtype=torch.float32)
        return torch.maximum(torch.minimum(taken, planner.high), planner.low)

    def rank(self, episode: Episode, step: int) -> StateRanking:
        """The candidates drawn at ``episode``'s step ``step``, ranked by the model and by the simulator."""
        assert episode.states is not None, "rank_plans checks that every episode stores its states"
        self.env.set_state(episode.states[step])
        # The model starts from the observation the planner saw; the simulator from the state behind it
        # (a restored state's touch sensors can differ from the recorded ones, which came out of a step).
        observation = episode.observations[step]
        points = self.model_planner.sample(self.centre(episode, step))
        with torch.inference_mode():
            predicted_rollout = self.model_planner.rollout(self.dynamics.start_state(observation), points)
            true_rollout = self.true_planner.rollout(self.simulator.start_state(None), points)
            predicted, predicted_rewards, valid = self.model_planner.score_rollout(predicted_rollout)
            true, true_rewards, true_valid = self.true_planner.score_rollout(true_rollout)
        keep = (valid & true_valid).numpy()
        # The candidates' predicted observations (member mean) against the simulator's at the same times: the
        # model's error under the planner's actions, which may be far from the data's.
        predicted_obs = predicted_rollout.observations.double().mean(0).numpy()[keep]  # [N, T_model, O]
        true_obs = true_rollout.observations[0].double().numpy()[keep]  # [N, T_control, O]
        # A model step spans whole control steps (a multiple of the data's); a horizon that is not a whole number
        # of model steps ends its last one past the simulator's, which is then left out.
        per_model_step = max(1, round(self.dynamics.dt / self.simulator.dt))
        true_obs = true_obs[:, per_model_step - 1 :: per_model_step]
        compared = min(predicted_obs.shape[1], true_obs.shape[1])
        predicted_obs, true_obs = predicted_obs[:, :compared], true_obs[:, :compared]
        squared = (predicted_obs - true_obs) ** 2 / self.obs_var
        candidate_mse = float(squared.mean()) if squared.size else float("nan")
        candidate_mse_last = float(squared[:, -1].mean()) if squared.size else float("nan")
        predicted_return, true_return = predicted.double().numpy(), true.double().numpy()
        true_per_step = true_rewards.double().mean(1).numpy()
        rho = spearman(predicted_return[keep], true_return[keep]) if keep.sum() > 1 else float("nan")
        picked = int(np.argmax(np.where(keep, predicted_return, -np.inf)))
        best, mean = true_per_step[keep].max(), true_per_step[keep].mean()
        regret = (best - true_per_step[picked]) / (best - mean) if best > mean else float("nan")
        return StateRanking(
            episode=int(episode.id if episode.id is not None else -1),
            step=step,
            spearman=rho,
            regret=float(regret),
            true_best=float(best),
            true_picked=float(true_per_step[picked]),
            true_mean=float(mean),
            predicted_picked=float(predicted_rewards[picked].double().mean()),
            candidate_mse=candidate_mse,
            candidate_mse_last=candidate_mse_last,
            # ``sample`` puts the centre first where the planner keeps its mean.
            true_centre=float(true_per_step[0]) if self.model_planner.config.keep_mean and keep[0] else float("nan"),
        )


def _observation_variance(dynamics: Dynamics, episodes: list) -> np.ndarray:
    """What errors are normalised by (the paper's normalised MSE): the variance per observation entry of the
    data the model learned from where it records it (a ``DynamicsEnsemble``'s ``obs_var``), so that the numbers
    compare across the states ranked at; else of the states' own episodes."""
    model_var = getattr(getattr(dynamics, "model", None), "obs_var", None)
    if isinstance(model_var, torch.Tensor) and tuple(model_var.shape) == (dynamics.obs_dim,):
        variance = model_var.detach().double().cpu().numpy()
    else:
        variance = np.concatenate([ep.observations for ep in episodes]).astype(np.float64).var(axis=0)
    return np.maximum(variance, 1e-12)


def _summarize(rows: list[StateRanking]) -> dict[str, Any]:
    summary: dict[str, Any] = {"n_states": len(rows)}
    for name in _MEASURES:
        values = np.array([getattr(r, name) for r in rows], dtype=np.float64)
        values = values[np.isfinite(values)]
        if len(values) == 0:
            summary[name] = dict.fromkeys(("median", "mean", "p20", "p80", "min", "max"), float("nan"))
            continue
        summary[name] = {"median": float(np.median(values)), **percentiles(values.tolist())}
    return summary
