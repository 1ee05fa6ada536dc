"""dm_control suite tasks as Gymnasium environments (``mbrl_gym/<domain>-<task>-v0``)."""

from mbrl_gym.envs.dmc_env import DMCEnv, make_dmc_env
from mbrl_gym.envs.layout import ObservationLayout
from mbrl_gym.envs.registry import register_envs, registered_env_ids
from mbrl_gym.envs.rewards import TaskReward
from mbrl_gym.envs.task_spec import TaskSpec, env_id, get_task_spec, parse_task_name

__all__ = [
    "DMCEnv",
    "ObservationLayout",
    "TaskReward",
    "TaskSpec",
    "env_id",
    "get_task_spec",
    "make_dmc_env",
    "parse_task_name",
    "register_envs",
    "registered_env_ids",
]
