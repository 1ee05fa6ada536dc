"""Every registered env works with no OpenGL backend; only render() refuses, with the install hint.

dm_control fixes its backend at import, so each case runs in a fresh interpreter. CI installs OSMesa (the
render tests then render for real); these subprocesses take it away, so the no-GL path is tested there too.
"""

import json
import os
import subprocess
import sys
import textwrap

import pytest

# Resets, steps and closes every id, then asks one env for a frame; prints a JSON report.
_SCRIPT = textwrap.dedent(
    """
    import ctypes.util, json, os, sys
    if sys.argv[1] == "mbrl_gym_chooses":
        ctypes.util.find_library = lambda name: None  # as on a machine without libOSMesa
    import gymnasium as gym
    import numpy as np
    import mbrl_gym
    from mbrl_gym.envs import registered_env_ids

    failures, steps = {}, 0
    for env_id in registered_env_ids():
        try:
            env = gym.make(env_id, time_limit_s=1.0)
            env.reset(seed=0)
            for _ in range(2):
                obs, reward, *_ = env.step(env.action_space.sample())
                assert np.all(np.isfinite(obs)) and np.isfinite(reward)
                steps += 1
            env.close()
        except Exception as error:
            failures[env_id] = f"{type(error).__name__}: {error}"
    env = gym.make("mbrl_gym/quadruped-escape-v0", render_mode="rgb_array")
    env.reset(seed=1)
    try:
        env.render()
        render = "rendered"
    except RuntimeError as error:
        render = str(error)
    print(json.dumps({"backend": os.environ.get("MUJOCO_GL"), "n_ids": len(registered_env_ids()),
                      "steps": steps, "failures": failures, "render": render}))
    """
)


@pytest.mark.parametrize("how", ["user_disables", "mbrl_gym_chooses"])
def test_every_env_resets_and_steps_without_opengl(how):
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM", "DISPLAY")}
    if how == "user_disables":
        env["MUJOCO_GL"] = "disable"
    result = subprocess.run(
        [sys.executable, "-c", _SCRIPT, how], env=env, capture_output=True, text=True, timeout=300, check=False
    )
    assert result.returncode == 0, result.stderr[-3000:]
    report = json.loads(result.stdout.strip().splitlines()[-1])
    assert report["backend"] == "disable"
    assert report["failures"] == {}
    assert report["n_ids"] == 51 and report["steps"] == 2 * 51
    assert "apt-get install libosmesa6" in report["render"] and "MUJOCO_GL=osmesa" in report["render"]
