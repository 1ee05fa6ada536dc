"""Evaluation: episodes -> normalised scores, percentiles, reward discrepancy, plots; a model's ranking of plans."""

from mbrl_gym.evaluation.episodes import EpisodeResult, run_episode, summarize
from mbrl_gym.evaluation.ranking import PlanRanking, StateRanking, planner_episodes, rank_plans
from mbrl_gym.evaluation.runner import (
    EvaluationConfig,
    episode_trajectories,
    evaluate,
    evaluation_episodes,
    finished_episodes,
)

__all__ = [
    "EpisodeResult",
    "EvaluationConfig",
    "episode_trajectories",
    "PlanRanking",
    "StateRanking",
    "evaluate",
    "evaluation_episodes",
    "finished_episodes",
    "planner_episodes",
    "rank_plans",
    "run_episode",
    "summarize",
]
