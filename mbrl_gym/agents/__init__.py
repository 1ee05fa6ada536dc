"""Agents that learn models and act with them: ``MPCAgent`` (model-based control in the loop)."""

from mbrl_gym.agents.mpc_agent import AgentConfig, MPCAgent, UniformRandomPolicy

__all__ = ["AgentConfig", "MPCAgent", "UniformRandomPolicy"]
