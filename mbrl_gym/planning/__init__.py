"""Planning: the dynamics interface, the true-model dynamics, CEM over control-point plans, MPCPolicy."""

from mbrl_gym.planning.cem import CEMPlanner, PlanResult
from mbrl_gym.planning.config import PAPER_PRESETS, TRUE_MODEL, PlannerConfig, planner_preset
from mbrl_gym.planning.dynamics import Dynamics, Rollout
from mbrl_gym.planning.learned import LearnedDynamics
from mbrl_gym.planning.mpc_policy import MPCPolicy, StepDiagnostics, learned_model_policy, true_model_policy
from mbrl_gym.planning.plans import PlanGrid
from mbrl_gym.planning.simulator import SimulatorDynamics

__all__ = [
    "CEMPlanner",
    "Dynamics",
    "LearnedDynamics",
    "MPCPolicy",
    "PAPER_PRESETS",
    "PlanGrid",
    "PlanResult",
    "PlannerConfig",
    "Rollout",
    "SimulatorDynamics",
    "StepDiagnostics",
    "TRUE_MODEL",
    "planner_preset",
    "learned_model_policy",
    "true_model_policy",
]
