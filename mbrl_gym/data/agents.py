"""The model-free agents collection can train: SB3's SAC, TD3, PPO and sb3-contrib's TQC."""

from __future__ import annotations

import importlib
import math
from typing import Any

import numpy as np
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm

ALGORITHMS: dict[str, str] = {
    "sac": "stable_baselines3:SAC",
    "td3": "stable_baselines3:TD3",
    "ppo": "stable_baselines3:PPO",
    "tqc": "sb3_contrib:TQC",
}

# Hyperparameters reported in the dataset's metadata when the algorithm has them.
_REPORTED = (
    "learning_rate",
    "buffer_size",
    "learning_starts",
    "batch_size",
    "tau",
    "gamma",
    "train_freq",
    "gradient_steps",
    "ent_coef",
    "target_entropy",
    "target_update_interval",
    "policy_delay",
    "target_policy_noise",
    "target_noise_clip",
    "top_quantiles_to_drop_per_net",
    "n_steps",
    "n_epochs",
    "gae_lambda",
    "clip_range",
    "vf_coef",
    "max_grad_norm",
    "use_sde",
    "policy_kwargs",
)


def algorithm_class(name: str) -> type[BaseAlgorithm]:
    """The SB3 class of ``"sac"``, ``"td3"``, ``"ppo"`` or ``"tqc"`` (``ValueError`` for others)."""
    key = name.lower()
    if key not in ALGORITHMS:
        raise ValueError(f"unknown algorithm {name!r}; choose one of {sorted(ALGORITHMS)}")
    module, cls = ALGORITHMS[key].split(":")
    return getattr(importlib.import_module(module), cls)


def is_off_policy(name: str) -> bool:
    return issubclass(algorithm_class(name), OffPolicyAlgorithm)


def default_hyperparams(name: str, total_timesteps: int) -> dict[str, Any]:
    """Collection's defaults on top of SB3's: a replay buffer no larger than the run (same results, less
    memory in every checkpoint). Everything else is the library's default."""
    if is_off_policy(name):
        return {"buffer_size": int(min(1_000_000, max(1, total_timesteps)))}
    return {}


def make_action_noise(name: str, sigma: float, action_dim: int):
    """TD3's Gaussian exploration noise (sigma in units of half the action range of [-1, 1] tasks)."""
    if name.lower() != "td3" or sigma <= 0:
        return None
    from stable_baselines3.common.noise import NormalActionNoise

    return NormalActionNoise(mean=np.zeros(action_dim), sigma=sigma * np.ones(action_dim))


def describe_hyperparams(model: BaseAlgorithm) -> dict[str, Any]:
    """The resolved hyperparameters of ``model`` as plain JSON values (schedules at their start value)."""
    out: dict[str, Any] = {"policy": type(model.policy).__name__, "n_envs": model.n_envs, "seed": model.seed}
    for name in _REPORTED:
        if hasattr(model, name):
            out[name] = _jsonable(getattr(model, name))
    if getattr(model, "action_noise", None) is not None:
        out["action_noise"] = repr(model.action_noise)
    return out


def _jsonable(value: Any) -> Any:
    if callable(value) and not isinstance(value, type):
        try:
            return _jsonable(value(1.0))  # an SB3 schedule at the start of training
        except TypeError:
            return repr(value)
    if isinstance(value, (np.generic,)):
        return value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    if isinstance(value, (bool, int, float, str)) or value is None:
        return value
    if hasattr(value, "frequency") and hasattr(value, "unit"):  # SB3's TrainFreq
        return [int(value.frequency), str(value.unit.value)]
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, type):
        return f"{value.__module__}.{value.__name__}"
    return repr(value)
