import math

import pytest

from mbrl_gym.envs import get_task_spec
from mbrl_gym.envs.limits import position_limits
from tests.envs.search import searched


def test_cartpole_cart_and_reacher_wrist_with_their_mjcf_ranges():
    assert get_task_spec("cartpole-swingup").position_limits == ((0, -1.8, 1.8),)  # slider range="-1.8 1.8"
    ((index, low, high),) = get_task_spec("reacher-hard").position_limits  # wrist range="-160 160" (degrees)
    assert index == 1 and math.isclose(low, -math.radians(160)) and math.isclose(high, math.radians(160))
    # The walker observes orientations and ball_in_cup the ball's free position: nothing to clip.
    assert get_task_spec("walker-walk").position_limits == () == get_task_spec("ball_in_cup-catch").position_limits


@pytest.mark.parametrize("task", ["cartpole-swingup", "finger-spin", "reacher-hard", "swimmer-swimmer6"])
def test_each_found_entry_reads_its_joints_position_and_the_state_is_restored(task):
    with searched(task, 3, position_limits) as (env, layout, found):
        physics = env.physics
        state = physics.get_state().copy()
        model = physics.model
        for index, low, high in found:
            # Some limited joint has this range, and putting it anywhere in it puts the entry there too.
            joints = [j for j in range(model.njnt) if model.jnt_limited[j] and tuple(model.jnt_range[j]) == (low, high)]
            matches = []
            for joint in joints:
                address = model.jnt_qposadr[joint]
                target = low + 0.83 * (high - low)  # not one of the places the search tried
                before = physics.data.qpos[address]
                physics.data.qpos[address] = target
                physics.forward()
                observed = layout.flatten(env.task.get_observation(physics))[index]
                moved = target - before
                physics.set_state(state)
                physics.forward()
                base = layout.flatten(env.task.get_observation(physics))[index]
                matches.append(math.isclose(observed - base, moved, abs_tol=1e-6))
            assert sum(matches) == 1, (task, index)
