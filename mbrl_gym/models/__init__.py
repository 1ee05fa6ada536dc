"""Dynamics models: stacked-weight ensembles, losses, metrics, training, checkpoints, Table 1 presets."""

from mbrl_gym.models.checkpoint import load_model, save_model
from mbrl_gym.models.config import MODEL_PRESETS, ModelConfig, TrainingConfig, model_preset
from mbrl_gym.models.data import MixedWindowSampler, Trajectories, WindowSampler, WindowSource, mixed_training
from mbrl_gym.models.ensemble import DynamicsEnsemble, EnsembleLinear
from mbrl_gym.models.trainer import FitResult, Trainer, TrainingDivergedError, evaluate_model, train_model

__all__ = [
    "MODEL_PRESETS",
    "DynamicsEnsemble",
    "EnsembleLinear",
    "FitResult",
    "MixedWindowSampler",
    "ModelConfig",
    "Trainer",
    "TrainingConfig",
    "TrainingDivergedError",
    "Trajectories",
    "WindowSampler",
    "WindowSource",
    "evaluate_model",
    "load_model",
    "mixed_training",
    "model_preset",
    "save_model",
    "train_model",
]
