import pytest
import torch

from mbrl_gym.planning import PAPER_PRESETS, PlanGrid
from mbrl_gym.planning.plans import interpolation_matrix, n_steps


def test_interpolation_is_exact_at_points_linear_between_and_holds_after_the_last():
    points = torch.tensor([[0.0], [1.0], [-1.0]])
    times = torch.tensor([0.0, 0.1, 0.05, 0.15, 0.2, 0.35], dtype=torch.float64)
    w = interpolation_matrix(times, point_dt=0.1, n_points=3).float()
    values = (w @ points)[:, 0]
    torch.testing.assert_close(values, torch.tensor([0.0, 1.0, 0.5, 0.0, -1.0, -1.0]))
    torch.testing.assert_close(w.sum(1), torch.ones(6))


def test_shift_moves_the_plan_earlier_in_time():
    grid = PlanGrid(horizon_s=0.4, point_dt=0.1, dynamics_dt=0.05)
    points = torch.tensor([[0.0], [1.0], [2.0], [3.0]])
    torch.testing.assert_close(grid.shifted(points, 0.1)[:, 0], torch.tensor([1.0, 2.0, 3.0, 3.0]))
    torch.testing.assert_close(grid.shifted(points, 0.05)[:, 0], torch.tensor([0.5, 1.5, 2.5, 3.0]))
    torch.testing.assert_close(grid.at(points, 0.25), torch.tensor([2.5]))
    actions = grid.actions(points[None])  # batched over particles
    assert actions.shape == (1, 8, 1)
    torch.testing.assert_close(actions[0, :3, 0], torch.tensor([0.0, 0.5, 1.0]))


@pytest.mark.parametrize(
    "task,points,steps",
    [
        ("cartpole-swingup", 63, 125),
        ("finger-spin", 19, 25),
        ("ball_in_cup-catch", 19, 19),
        ("walker-walk", 10, 50),
        ("humanoid-stand", 25, 50),
    ],
)
def test_paper_presets_give_table_1_counts(task, points, steps):
    cfg = PAPER_PRESETS[task]
    grid = PlanGrid(cfg.horizon_s, cfg.point_dt, cfg.dynamics_dt)
    assert (grid.n_points, grid.n_steps) == (points, steps)


def test_grid_rejects_non_positive_times():
    with pytest.raises(ValueError, match="positive"):
        PlanGrid(0.0, 0.1, 0.01)
    assert n_steps(1.25, 0.01) == 125 and n_steps(0.75, 0.04) == 19
