"""ball_in_cup-catch's planning objective over the ball's position, straight to the cup or over its rim.

The surrogate reward (1 in the cup, Gaussian in the distance to it) is drawn over the ball centre's position in
the cup's frame for the paper's straight-line distance and for the ``rim_path`` option, with the cup's walls.
Given evaluation folders, it also marks where their episodes held the ball before dm_control first counted a
catch (from each ``trajectories/*.npz``), say a learned model's missed catches:

    python examples/ball_in_cup_reward_map.py --out docs/figures/ball_in_cup-rim-path-reward.png \
        --episodes-from runs/eval/ball_in_cup-catch-500eps-det-dt005
"""

from __future__ import annotations

import argparse
from pathlib import Path

import gymnasium as gym
import numpy as np

import mbrl_gym  # noqa: F401  (registers the environments)
from mbrl_gym.common.plotting import pyplot, save_figure
from mbrl_gym.envs.task_spec import task_reward
from mbrl_gym.evaluation.runner import episode_trajectories

TASK = "ball_in_cup-catch"


def cup_geometry() -> tuple[np.ndarray, list[tuple[np.ndarray, np.ndarray]]]:
    """The ball's body position in the cup's frame (m), and the cup's wall capsules as (start, end) in that frame."""
    env = gym.make(f"mbrl_gym/{TASK}-v0").unwrapped
    try:
        named = env.physics.named.model
        ball_in_cup_frame = named.body_pos["ball"][[0, 2]] - named.body_pos["cup"][[0, 2]]
        walls = []
        for i in range(5):
            name = f"cup_part_{i}"
            centre = named.geom_pos[name][[0, 2]]
            # A capsule's axis is its own frame's z (rotated by its quaternion); its half-length is size[1].
            w, x, y, z = named.geom_quat[name]
            direction = np.array([2 * (x * z + w * y), 1 - 2 * (x * x + y * y)])
            half = float(named.geom_size[name][1])
            walls.append((centre - half * direction, centre + half * direction))
        return ball_in_cup_frame, walls
    finally:
        env.close()


def reward_map(options: dict[str, float], xs: np.ndarray, zs: np.ndarray, ball_in_cup_frame: np.ndarray) -> np.ndarray:
    """The reward ``[len(zs), len(xs)]`` with the cup at rest at the origin and the ball centre at (x, z)."""
    reward = task_reward(TASK, options)
    grid_x, grid_z = np.meshgrid(xs, zs)
    obs = np.zeros((*grid_x.shape, reward.obs_dim))
    obs[..., 2] = grid_x - ball_in_cup_frame[0]
    obs[..., 3] = grid_z - ball_in_cup_frame[1]
    return reward(obs, np.zeros((*grid_x.shape, reward.action_dim)))


def ball_before_catch(folder: str | Path, ball_in_cup_frame: np.ndarray) -> np.ndarray:
    """The ball centre in the cup's frame ``[N, 2]`` over every episode's steps before its first catch."""
    points = []
    for episode in episode_trajectories(folder).values():
        task = np.asarray(episode.infos["task_reward"])
        caught = np.flatnonzero(task >= 1.0)
        end = int(caught[0]) if caught.size else len(task)
        position = np.asarray(episode.observations[1 : end + 1, :4], dtype=np.float64)
        points.append(position[:, 2:4] - position[:, 0:2] + ball_in_cup_frame)
    return np.concatenate(points) if points else np.zeros((0, 2))


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", default="ball_in_cup_reward_map.png", help="the figure (PNG)")
    parser.add_argument("--episodes-from", nargs="*", default=[], help="evaluation folders whose balls to mark")
    parser.add_argument("--resolution", type=int, default=241, help="grid points per axis")
    args = parser.parse_args(argv)
    ball_in_cup_frame, walls = cup_geometry()
    xs = np.linspace(-0.3, 0.3, args.resolution)
    zs = np.linspace(-0.45, 0.25, args.resolution)
    maps = {"straight (the paper's)": {}, "rim_path=1": {"rim_path": 1.0}}
    points = [ball_before_catch(f, ball_in_cup_frame) for f in args.episodes_from]
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(9, 5), sharey=True)
    result: dict = {"out": str(args.out)}
    for ax, (title, options) in zip(axes, maps.items(), strict=True):
        values = reward_map(options, xs, zs, ball_in_cup_frame)
        image = ax.pcolormesh(xs, zs, values, vmin=0, vmax=1, cmap="viridis", shading="auto")
        for start, end in walls:
            ax.plot([start[0], end[0]], [start[1], end[1]], color="w", lw=3, solid_capstyle="round")
        for p in points:
            ax.plot(p[:, 0], p[:, 1], ".", color="tab:red", ms=1.5, alpha=0.4)
        ax.set_title(f"planning reward, {title}")
        ax.set_xlabel("ball x relative to the cup (m)")
        ax.set_aspect("equal")
        result[title] = {
            "under_the_cup": float(reward_map(options, np.zeros(1), np.array([-0.115]), ball_in_cup_frame)[0, 0])
        }
    axes[0].set_ylabel("ball z relative to the cup (m)")
    fig.colorbar(image, ax=axes, shrink=0.8, label="reward per step")
    if points:
        fig.suptitle("red: the ball before the first catch in " + ", ".join(Path(f).name for f in args.episodes_from))
    save_figure(fig, Path(args.out))
    result["points"] = int(sum(len(p) for p in points))
    return result


if __name__ == "__main__":
    print(main())
