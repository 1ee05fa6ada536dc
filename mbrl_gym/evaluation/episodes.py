"""One planned episode and the summaries the paper reports (mean with 20th/80th percentiles)."""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import gymnasium as gym
import numpy as np

from mbrl_gym.common.stats import percentiles
from mbrl_gym.data.episode import Episode, EpisodeRecorder
from mbrl_gym.planning.mpc_policy import MPCPolicy


@dataclass
class EpisodeResult:
    """One episode of a policy.

    Attributes:
        seed: the environment's reset seed.
        score: normalised score on the env's reward (dense by default): sum x 1000 / steps.
        task_score: the same on dm_control's own reward.
        steps: control steps.
        wall_s: wall time of the episode.
        replan_time_s: median wall time per replan.
        reward_discrepancy: per step, predicted minus observed reward (the paper's Fig. 6).
        trajectory: what happened, where ``run_episode`` was asked to keep it: the observations, actions,
            rewards and dm_control's rewards (``infos["task_reward"]``) as an ``Episode``; not part of
            ``to_dict`` (an evaluation folder stores it beside the record, as an ``.npz``).
    """

    seed: int
    score: float
    task_score: float
    steps: int
    wall_s: float
    replan_time_s: float
    reward_discrepancy: list[float] = field(default_factory=list, repr=False)
    trajectory: Episode | None = field(default=None, repr=False, compare=False)

    def to_dict(self) -> dict[str, Any]:
        record = asdict(replace(self, trajectory=None))
        del record["trajectory"]
        return record


def run_episode(
    env: gym.Env, policy: MPCPolicy, seed: int, progress: Any = None, keep_trajectory: bool = False
) -> EpisodeResult:
    """Run one episode of ``policy`` on ``env`` from ``reset(seed=seed)``; with ``keep_trajectory``, the
    result's ``trajectory`` holds what the policy saw and did (for looking at how an episode failed)."""
    obs, _ = env.reset(seed=seed)
    policy.reset()
    started = time.perf_counter()
    info: dict[str, Any] = {}
    done = False
    episode_start = np.ones(1, dtype=bool)
    recorder = EpisodeRecorder(obs, info_keys=("task_reward",)) if keep_trajectory else None
    steps = 0
    while not done:
        action, _ = policy.predict(obs, episode_start=episode_start)
        episode_start[:] = False
        obs, reward, terminated, truncated, info = env.step(action)
        steps += 1
        done = terminated or truncated
        if recorder is not None:
            recorder.step(action, float(reward), obs, terminated, truncated, info)
        if progress is not None:
            progress.update(1)
    # The last step's observed reward is known now, from the final observation.
    policy.predict(obs)
    history = policy.diagnostics()[:steps]
    replans = [d.planning_time_s for d in history if d.replanned]
    return EpisodeResult(
        seed=seed,
        score=float(info["score"]),
        task_score=float(info["task_score"]),
        steps=steps,
        wall_s=time.perf_counter() - started,
        replan_time_s=float(np.median(replans)) if replans else 0.0,
        reward_discrepancy=[float(d.reward_discrepancy) for d in history if d.reward_discrepancy is not None],
        trajectory=recorder.episode(seed=seed) if recorder is not None else None,
    )


def summarize(results: list[EpisodeResult]) -> dict[str, Any]:
    """Scores (env reward and dm_control's) as mean/percentiles, replan time, reward discrepancy."""
    if not results:
        raise ValueError("no episodes to summarise")
    discrepancy = np.concatenate([np.asarray(r.reward_discrepancy) for r in results]) if results else np.zeros(0)
    return {
        "episodes": len(results),
        "score": percentiles([r.score for r in results]),
        "task_score": percentiles([r.task_score for r in results]),
        "replan_time_s_median": float(np.median([r.replan_time_s for r in results])),
        "reward_discrepancy_mean": float(discrepancy.mean()) if discrepancy.size else float("nan"),
        "reward_discrepancy_p20_p80": (
            [float(np.percentile(discrepancy, 20)), float(np.percentile(discrepancy, 80))] if discrepancy.size else []
        ),
    }
