"""A rendered environment is freed by reference counting, so its GL context never reaches the cyclic GC.

dm_control frees a GL context on its render thread. When the cyclic garbage collector frees one, the
thread's executor is torn down first and the context's ``__del__`` waits for it forever; the exception
pytest-timeout raises there is swallowed by ``__del__``, so such a hang outlives any per-test timeout.
The sequence runs in a subprocess with a deadline so a regression fails instead of hanging the suite.
"""

import gc
import subprocess
import sys
import textwrap
import weakref

import gymnasium as gym

import mbrl_gym  # noqa: F401
from mbrl_gym.envs.task_spec import load_dm_env


def _rendered_env():
    env = gym.make("mbrl_gym/cartpole-swingup-v0", render_mode="rgb_array", render_width=32, render_height=24)
    env.reset(seed=0)
    try:
        env.render()
    except RuntimeError:
        pass  # no OpenGL here: the physics must still be free of cycles
    return env


def test_a_rendered_env_and_its_physics_are_freed_without_the_cyclic_gc():
    gc.collect()
    gc.disable()
    try:
        env = _rendered_env()
        physics = weakref.ref(env.unwrapped.physics)
        env.close()
        del env
        assert physics() is None, "a reference cycle keeps the physics (and any GL context) for the cyclic GC"
        dm_env, _ = load_dm_env("cartpole", "swingup", 0.01)
        physics = weakref.ref(dm_env.physics)
        del dm_env
        assert physics() is None
    finally:
        gc.enable()


_SCRIPT = textwrap.dedent(
    """
    import gc
    import gymnasium as gym
    import numpy as np
    import mbrl_gym

    env = gym.make("mbrl_gym/cartpole-swingup-v0", render_mode="rgb_array", render_width=32, render_height=24)
    env.reset(seed=0)
    try:
        frame = env.render()
        rendered = frame.shape == (24, 32, 3)
    except RuntimeError:
        rendered = False
    del env  # not closed, as users do
    gc.collect()
    envs = gym.make_vec("mbrl_gym/cartpole-swingup-v0", num_envs=3, vectorization_mode="sync")
    envs.reset(seed=0)
    envs.step(np.zeros((3, 1), np.float32))
    envs.close()
    print("rendered" if rendered else "no-gl", "done")
    """
)


def test_building_envs_after_an_unclosed_rendered_env_does_not_hang():
    result = subprocess.run([sys.executable, "-c", _SCRIPT], capture_output=True, text=True, timeout=120, check=False)
    assert result.returncode == 0, result.stderr[-3000:]
    assert result.stdout.strip().endswith("done")
