"""Agents that learn models and act with them.

- ``MPCAgent`` / ``AgentConfig`` (``config.py``): model-based control in the loop (act with MPC on the learned
  ensemble, keep the episodes, retrain), with Stable-Baselines3's algorithm surface (``mbrl-gym learn``).
- ``UniformRandomPolicy`` / ``ColoredNoisePolicy`` (``exploration.py``): the actions before there is a model.
- ``ValueEnsemble`` / ``fit_value``: a learned terminal value for the planner (TD(lambda) on real transitions).
- ``distill.distill`` / ``DistillConfig`` (``config.py``): the planner distilled into an SB3 TD3 actor (behaviour
  cloning + DAgger, ``mbrl-gym distill``); the function keeps to its module, whose name it shares. The student
  itself, its fit and its ``predict`` timing against the teacher's, are in ``student.py``.
"""

from mbrl_gym.agents.config import AgentConfig, DistillConfig
from mbrl_gym.agents.distill import DistillResult
from mbrl_gym.agents.exploration import ColoredNoisePolicy, UniformRandomPolicy
from mbrl_gym.agents.mpc_agent import MPCAgent
from mbrl_gym.agents.student import time_predict
from mbrl_gym.agents.value import (
    ValueConfig,
    ValueEnsemble,
    check_value_matches,
    fit_value,
    load_value,
    planner_config_for,
    save_value,
)

__all__ = [
    "AgentConfig",
    "ColoredNoisePolicy",
    "DistillConfig",
    "DistillResult",
    "MPCAgent",
    "UniformRandomPolicy",
    "ValueConfig",
    "ValueEnsemble",
    "check_value_matches",
    "fit_value",
    "load_value",
    "planner_config_for",
    "save_value",
    "time_predict",
]
