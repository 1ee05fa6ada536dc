"""The cross-entropy method over control-point plans (the paper's planner, after iCEM)."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import torch

from mbrl_gym.planning.config import PlannerConfig
from mbrl_gym.planning.dynamics import Dynamics, Rollout
from mbrl_gym.planning.noise import colored_noise
from mbrl_gym.planning.plans import PlanGrid

TerminalValue = Callable[[torch.Tensor], torch.Tensor]


def check_terminal_value(
    config: PlannerConfig, dynamics_dt: float, discount: float, value_dt: float, what: str = "the terminal value"
) -> None:
    """Check that a terminal value sums the rewards the planner sums, the same way.

    A value trained with gamma per step of ``value_dt`` seconds only continues a plan's return
    ``sum_t gamma^t r_t`` if the plan discounts by the same gamma per step of the same length.

    Args:
        config: the planner's settings (its ``discount``).
        dynamics_dt: seconds per step of the dynamics the planner rolls out.
        discount: the value's gamma per step.
        value_dt: seconds per step of the rewards the value sums.
        what: the value's name in the error.

    Raises:
        ValueError: the discounts or the steps differ, naming both.
    """
    if not math.isclose(dynamics_dt, value_dt, rel_tol=1e-9, abs_tol=1e-12):
        raise ValueError(
            f"{what} sums rewards {value_dt} s apart but the planner's dynamics step is {dynamics_dt} s; fit the "
            "value on transitions at the dynamics' step (Trajectories.subsample) or plan with a model of its step"
        )
    if not math.isclose(config.discount, discount, rel_tol=1e-9, abs_tol=1e-12):
        raise ValueError(
            f"{what} was trained with discount {discount} per step but PlannerConfig.discount is "
            f"{config.discount}; plan with config.replace(discount={discount})"
        )


@dataclass
class PlanResult:
    """One replan's outcome.

    Attributes:
        points: the chosen plan's control points ``[K, A]``.
        predicted_rewards: its predicted reward per dynamics step ``[T]``, averaged over members.
        predicted_return: the score the plan was chosen by: their sum (discounted by
            ``PlannerConfig.discount``), plus the terminal value if one is used, less the uncertainty
            penalty if one is set (``PlannerConfig.uncertainty_penalty``).
        n_valid: sequences that did not diverge, out of ``n_evaluated``.
    """

    points: torch.Tensor
    predicted_rewards: torch.Tensor
    predicted_return: float
    n_valid: int
    n_evaluated: int


class CEMPlanner:
    """Samples plans around a mean with colored noise, scores them by rolling out the dynamics,
    and returns the best (argmax) or the refitted elite mean.

    Args:
        dynamics: what the plans are rolled out through.
        config: the planner settings (horizon, control points, particles, noise, ...).
        terminal_value: optional value of the last predicted observation ``[E, N, obs_dim] -> [E, N]``,
            added to each member's return discounted by ``gamma^T`` (default none, as in the paper). One
            that says its ``discount`` and ``dt`` (directly, or as a bound method of an object that has
            them, such as ``ValueEnsemble.terminal_value``) is checked against the config's discount and
            the dynamics' step (``check_terminal_value``).
        seed: seed of the planner's own random generator.
    """

    def __init__(
        self,
        dynamics: Dynamics,
        config: PlannerConfig,
        terminal_value: TerminalValue | None = None,
        seed: int | None = 0,
    ):
        # The config records how a plan was made, so it must say what the dynamics really run in.
        dynamics_precision = getattr(dynamics, "precision", "fp32")
        if config.precision != dynamics_precision:
            raise ValueError(
                f"PlannerConfig.precision is {config.precision!r} but {type(dynamics).__name__} rolls out in "
                f"{dynamics_precision!r}; give both the same (LearnedDynamics(..., precision=...)), the simulator "
                "runs in 'fp32' only"
            )
        reward_options = getattr(dynamics.reward, "options", {})
        if config.reward_options != reward_options:
            raise ValueError(
                f"PlannerConfig.reward_options is {config.reward_options} but {type(dynamics).__name__} scores with a "
                f"reward built with {reward_options}; build the dynamics with the planner's "
                "(SimulatorDynamics(..., reward_options=...), LearnedDynamics.from_checkpoint(..., reward_options=...))"
            )
        self.dynamics = dynamics
        self.config = config
        if terminal_value is not None:
            owner = getattr(terminal_value, "__self__", terminal_value)
            value_discount, value_dt = getattr(owner, "discount", None), getattr(owner, "dt", None)
            if value_discount is not None and value_dt is not None:
                check_terminal_value(config, dynamics.dt, float(value_discount), float(value_dt), type(owner).__name__)
        self.terminal_value = terminal_value
        self.grid = PlanGrid(config.horizon_s, config.point_dt, dynamics.dt, getattr(dynamics, "action_substeps", 1))
        # gamma^t per dynamics step t and gamma^T for the terminal value; None when undiscounted, so that
        # gamma = 1 sums exactly as before.
        self.step_discounts: torch.Tensor | None = None
        self.terminal_discount = 1.0
        if config.discount != 1.0:
            self.step_discounts = config.discount ** torch.arange(self.grid.n_steps, dtype=torch.float64)
            self.step_discounts = self.step_discounts.to(torch.float32)
            self.terminal_discount = config.discount**self.grid.n_steps
        self.low = torch.tensor(dynamics.action_low, dtype=torch.float32)
        self.high = torch.tensor(dynamics.action_high, dtype=torch.float32)
        half_range = (self.high - self.low) / 2
        # Unbounded actions (a few suite tasks) get unit-scale noise.
        self.noise_scale = torch.where(torch.isfinite(half_range), half_range, torch.ones_like(half_range))
        self.generator = torch.Generator().manual_seed(0 if seed is None else int(seed))

    def seed(self, seed: int) -> None:
        """Restart the sampling noise from ``seed``, as if the planner had been built with it."""
        self.generator.manual_seed(int(seed))

    def initial_points(self) -> torch.Tensor:
        """The plan before any information: the middle of the action bounds (0 where unbounded)."""
        middle = (self.low + self.high) / 2
        middle = torch.where(torch.isfinite(middle), middle, torch.zeros_like(middle))
        return middle.expand(self.grid.n_points, -1).clone()

    def plan(self, start: Any, mean: torch.Tensor | None = None) -> PlanResult:
        """Optimise a plan from ``start`` around ``mean`` [K, A] (the warm start; default the middle)."""
        cfg = self.config
        mean = self.initial_points() if mean is None else mean.to(torch.float32)
        std = torch.full_like(mean, cfg.noise_std) * self.noise_scale
        best_points, best_rewards, best_return = mean, None, -float("inf")
        elite_rewards = None
        n_valid = n_evaluated = 0
        for _ in range(cfg.n_iterations):
            points = self.sample(mean, std)
            returns, rewards, valid = self.score(start, points)
            n_valid += int(valid.sum())
            n_evaluated += len(valid)
            if not valid.any():
                continue
            top = torch.argmax(returns)
            if returns[top] > best_return:
                best_return, best_points, best_rewards = float(returns[top]), points[top], rewards[top]
            elite_index = torch.topk(returns, min(cfg.n_elites, int(valid.sum()))).indices
            elites = points[elite_index]
            elite_rewards = rewards[elite_index].mean(0)
            mean = elites.mean(0)
            if len(elites) > 1:
                std = elites.std(0)
        if best_rewards is None or elite_rewards is None:  # no valid rollout in any iteration
            return PlanResult(mean, torch.zeros(self.grid.n_steps), float("nan"), 0, n_evaluated)
        if cfg.argmax:
            return PlanResult(best_points, best_rewards, best_return, n_valid, n_evaluated)
        # The elite mean itself was not rolled out; its prediction is the elites' average.
        return PlanResult(mean, elite_rewards, float(self._discounted_sum(elite_rewards)), n_valid, n_evaluated)

    def _discounted_sum(self, rewards: torch.Tensor) -> torch.Tensor:
        """``sum_t gamma^t r_t`` over the last axis of ``rewards`` ``[..., T]``."""
        if self.step_discounts is None:
            return rewards.sum(-1)
        return (rewards * self.step_discounts.to(rewards.device)).sum(-1)

    def sample(self, mean: torch.Tensor, std: torch.Tensor | None = None) -> torch.Tensor:
        """``n_particles`` candidate plans ``[N, K, A]`` around ``mean`` [K, A]: colored noise of ``std`` [K, A]
        (default ``noise_std`` of the action half-range), the mean itself first where ``keep_mean``, all
        clipped to the action bounds. Draws from the planner's generator."""
        cfg = self.config
        if std is None:
            std = torch.full_like(mean, cfg.noise_std) * self.noise_scale
        noise = colored_noise(cfg.noise_beta, cfg.n_particles, self.grid.n_points, mean.shape[1], self.generator)
        points = mean + std * noise
        if cfg.keep_mean:
            points[0] = mean
        return torch.maximum(torch.minimum(points, self.high), self.low)

    def score(self, start: Any, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Score plans ``points`` [N, K, A] from ``start`` as the planner ranks them.

        Returns each plan's return ``[N]`` (the member-averaged discounted sum, plus the terminal value,
        less the uncertainty penalty; -inf where the rollout diverged), the member-averaged rewards
        ``[N, T]`` and validity ``[N]``.
        """
        return self.score_rollout(self.rollout(start, points))

    def rollout(self, start: Any, points: torch.Tensor) -> Rollout:
        """Roll plans ``points`` [N, K, A] out through the dynamics, at the dynamics' step."""
        with torch.inference_mode():
            return self.dynamics.rollout(start, self.grid.actions(points))

    def score_rollout(self, rollout: Rollout) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``score`` of plans already rolled out (``rollout``)."""
        member_rewards = rollout.rewards.to(torch.float32)  # [E, N, T]
        member_returns = self._discounted_sum(member_rewards)
        if self.terminal_value is not None:
            with torch.inference_mode():  # the rollout's tensors are inference tensors; a value net needs no graph
                terminal = self.terminal_value(rollout.observations[:, :, -1]).to(torch.float32)
            if tuple(terminal.shape) != tuple(member_returns.shape):
                raise ValueError(
                    f"the terminal value returned shape {tuple(terminal.shape)} for observations of shape "
                    f"{tuple(rollout.observations[:, :, -1].shape)}; it must return one value per member and "
                    f"sequence, {tuple(member_returns.shape)}"
                )
            member_returns = member_returns + (
                terminal if self.terminal_discount == 1.0 else self.terminal_discount * terminal
            )
        returns = member_returns.mean(0)
        if self.config.uncertainty_penalty != 0 and len(member_returns) > 1:
            # On the return, not per step: the members' per-step differences are correlated along a
            # rollout, so summing per-step spreads would overstate the uncertainty of the whole plan.
            returns = returns - self.config.uncertainty_penalty * member_returns.std(0, correction=0)
        rewards = member_rewards.mean(0)
        valid = rollout.valid & torch.isfinite(returns)
        returns = torch.where(valid, returns, torch.full_like(returns, -float("inf")))
        return returns, rewards, valid
