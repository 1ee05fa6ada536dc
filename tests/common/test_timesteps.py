import pytest

from mbrl_gym.common.timesteps import multiple_of


@pytest.mark.parametrize(
    ("step", "base", "count"),
    [(0.02, 0.002, 10), (0.01, 0.01, 1), (0.05, 0.01, 5), (0.04, 0.005, 8), (1.0, 0.0025, 400), (0.005, 0.0025, 2)],
)
def test_whole_multiples_despite_float_round_off(step, base, count):
    assert multiple_of(step, base) == count


@pytest.mark.parametrize(
    ("step", "base"),
    [
        (0.015, 0.01),
        (0.005, 0.01),
        (0.0201, 0.002),
        (0.02 * (1 + 1e-5), 0.002),
        (0.0, 0.01),
        (-0.02, 0.01),
        (float("nan"), 0.01),
        (0.02, float("inf")),
        (0.02, 0.0),
    ],
)
def test_not_a_whole_multiple(step, base):
    assert multiple_of(step, base) is None


def test_the_tolerance_is_relative_to_the_count():
    assert multiple_of(0.02 * (1 + 1e-7), 0.002) == 10
    assert multiple_of(1000 * 0.001 * (1 + 1e-7), 0.001) == 1000
