"""Evaluation: episodes -> normalised scores, percentiles, reward discrepancy, plots."""

from mbrl_gym.evaluation.episodes import EpisodeResult, run_episode, summarize
from mbrl_gym.evaluation.runner import EvaluationConfig, evaluate, finished_episodes

__all__ = ["EpisodeResult", "EvaluationConfig", "evaluate", "finished_episodes", "run_episode", "summarize"]
