"""One module per dm_control domain: its batched rewards, registered on import."""

from mbrl_gym.envs.tasks import ball_in_cup, cartpole, finger, humanoid, pendulum, reacher, walker

__all__ = ["ball_in_cup", "cartpole", "finger", "humanoid", "pendulum", "reacher", "walker"]
