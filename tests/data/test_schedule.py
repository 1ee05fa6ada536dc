"""Snapshot timesteps: the first early, the rest evenly spaced, clear errors where they do not fit."""

import pytest

from mbrl_gym.data.schedule import check_snapshot_steps, snapshot_schedule


def test_five_snapshots_over_100k_steps_of_1000_step_episodes():
    steps = snapshot_schedule(100_000, 5, granularity=1000)
    assert steps == [2000, 27000, 51000, 76000, 100000]  # first at 2%, then evenly spaced to the end


def test_schedule_respects_granularity_start_and_an_explicit_first():
    steps = snapshot_schedule(1200, 4, first_timestep=350, granularity=100, start=200)
    assert steps[0] == 400 and steps[-1] == 1200  # 350 rounds up to the next boundary after the start
    assert all((s - 200) % 100 == 0 for s in steps)
    assert steps == sorted(set(steps))
    assert snapshot_schedule(50, 1, granularity=10) == [50]


@pytest.mark.parametrize(
    "args, message",
    [
        ((3000, 5, None, 1000), "5 snapshots do not fit in 3000 training timesteps"),
        ((100, 0, None, 1), "n_snapshots must be a positive integer"),
        ((0, 1, None, 1), "total_timesteps must be a positive integer"),
        ((1000, 3, 5000, 10), "outside training"),
        ((1000, 10, 950, 10), "would repeat timesteps"),
    ],
)
def test_snapshots_that_do_not_fit_are_refused_by_name(args, message):
    with pytest.raises(ValueError, match=message):
        snapshot_schedule(*args)


def test_explicit_snapshot_steps_must_increase_and_fall_on_boundaries():
    assert check_snapshot_steps([10, 30, 60], granularity=10) == [10, 30, 60]
    with pytest.raises(ValueError, match="strictly increasing"):
        check_snapshot_steps([30, 10])
    with pytest.raises(ValueError, match=r"\[25\] do not fall on a training boundary"):
        check_snapshot_steps([10, 25, 40], granularity=10)
    with pytest.raises(ValueError, match="empty"):
        check_snapshot_steps([])
