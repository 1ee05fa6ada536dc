import mujoco
import numpy as np
import pytest
from dm_control import suite

from mbrl_gym.envs import get_task_spec
from mbrl_gym.envs.angles import UNLIMITED_ANGLES, angle_dims
from mbrl_gym.envs.layout import ObservationLayout
from mbrl_gym.envs.task_spec import load_dm_env
from mbrl_gym.models import model_preset


def raw_angle_entries(domain: str, task: str) -> tuple[ObservationLayout, tuple[int, ...]]:
    """The task's layout and the flat observation entries that grow by exactly 2 pi when an unlimited hinge
    turns once more (the pose, and so every other observation, stays): dm_control's own observation."""
    env, _ = load_dm_env(domain, task, seed=0)
    try:
        env.reset()
        physics, model = env.physics, env.physics.model
        layout = ObservationLayout.from_spec(env.observation_spec())
        physics.forward()
        before = layout.flatten(env.task.get_observation(physics))
        found = set()
        for joint in range(model.njnt):
            if model.jnt_type[joint] != mujoco.mjtJoint.mjJNT_HINGE or model.jnt_limited[joint]:
                continue
            qpos = physics.data.qpos.copy()
            physics.data.qpos[model.jnt_qposadr[joint]] += 2 * np.pi
            physics.forward()
            after = layout.flatten(env.task.get_observation(physics))
            physics.data.qpos[:] = qpos
            physics.forward()
            found.update(np.flatnonzero(np.abs(after - before - 2 * np.pi) < 1e-6).tolist())
        return layout, tuple(sorted(found))
    finally:
        env.close()


@pytest.mark.parametrize("domain, task", sorted(suite.ALL_TASKS))
def test_declared_angles_are_exactly_the_observations_raw_unlimited_hinge_angles(domain, task):
    layout, raw_angles = raw_angle_entries(domain, task)
    assert angle_dims(domain, layout) == raw_angles


def test_reacher_shoulder_is_the_one_angle_and_the_model_preset_reads_it():
    assert get_task_spec("reacher-hard").angle_dims == (0,)  # the spec takes them from the table
    assert set(UNLIMITED_ANGLES) == {"cheetah", "fish", "hopper", "reacher"}
    model, _ = model_preset("reacher-hard")
    assert model.angle_dims == (0,)
    assert model_preset("cartpole-swingup")[0].angle_dims == ()
    assert model_preset("reacher-easy", "stochastic")[0].angle_dims == (0,)


def test_angle_dims_out_of_an_entry_is_a_clear_error(monkeypatch):
    monkeypatch.setitem(UNLIMITED_ANGLES, "reacher", {"position": (2,)})
    layout = ObservationLayout({"position": 2, "to_target": 2, "velocity": 2})
    with pytest.raises(ValueError, match="angle element 2 of observation entry 'position' is out of range"):
        angle_dims("reacher", layout)
