"""Models in gym loops: learn one from any agent's experience, or step one as an environment."""

from mbrl_gym.wrappers.learned_env import LearnedModelEnv
from mbrl_gym.wrappers.model_learning import ModelLearningWrapper

__all__ = ["LearnedModelEnv", "ModelLearningWrapper"]
