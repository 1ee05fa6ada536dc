import mujoco
import numpy as np
import pytest
from dm_control import suite

from mbrl_gym.envs import get_task_spec
from mbrl_gym.envs.angles import UNLIMITED_ANGLES, angle_dims, cosine_sine_pairs
from mbrl_gym.envs.layout import ObservationLayout
from mbrl_gym.envs.task_spec import load_dm_env
from mbrl_gym.models import model_preset
from tests.envs.search import searched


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


def test_cosine_sine_pairs_of_cartpole_walker_and_acrobot():
    assert get_task_spec("cartpole-swingup").unit_pairs == ((1, 2),)  # the pole's (cos, sin) in position
    assert get_task_spec("walker-walk").unit_pairs == tuple((i, i + 1) for i in range(0, 14, 2))  # 7 bodies' (xx, xz)
    assert get_task_spec("acrobot-swingup").unit_pairs == ((0, 2), (1, 3))  # horizontal(2) then vertical(2)
    # Raw angles, a fingertip's offset, limited joints: no pair.
    assert get_task_spec("reacher-hard").unit_pairs == () == get_task_spec("finger-spin").unit_pairs


@pytest.mark.parametrize("task", ["cartpole-swingup", "walker-walk", "acrobot-swingup", "pendulum-swingup"])
def test_found_pairs_stay_on_the_unit_circle_along_a_simulated_episode_and_the_state_is_restored(task):
    with searched(task, 1, cosine_sine_pairs) as (env, layout, pairs):
        spec, rng = env.action_spec(), np.random.default_rng(0)
        observations = []
        for _ in range(100):
            step = env.step(rng.uniform(spec.minimum, spec.maximum, spec.shape))
            observations.append(layout.flatten(step.observation))
        obs = np.stack(observations)
        for i, j in pairs:  # dm_control's own observations, not the poses the search tried
            np.testing.assert_allclose(obs[:, i] ** 2 + obs[:, j] ** 2, 1.0, atol=1e-9)
            assert obs[:, i].std() > 1e-3 and obs[:, j].std() > 1e-3
