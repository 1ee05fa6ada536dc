"""Bridges to other RL libraries. Each submodule imports its library lazily, on first use.

- ``mbrl_gym.integrations.torchrl``: TorchRL environments, the MPC policy as a TensorDict module,
  model training from a TorchRL replay buffer.
"""
