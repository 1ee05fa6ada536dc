"""mbrl_gym: learn dynamics models of DeepMind Control tasks and plan with them (CEM-MPC).

Importing the package registers every dm_control suite task as ``mbrl_gym/<domain>-<task>-v0``.
"""

from mbrl_gym._gl import choose_gl_backend
from mbrl_gym.common.threads import prefer_passive_waits

choose_gl_backend()
prefer_passive_waits()  # before anything loads torch's OpenMP (see mbrl_gym.common.threads)

from mbrl_gym.envs import DMCEnv, TaskSpec, get_task_spec, make_dmc_env, register_envs  # noqa: E402

__version__ = "0.1.0"

register_envs()

__all__ = ["DMCEnv", "TaskSpec", "__version__", "get_task_spec", "make_dmc_env", "register_envs"]
