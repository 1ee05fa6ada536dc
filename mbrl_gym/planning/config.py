"""Planner configuration and the paper's Table 1 presets per task."""

from __future__ import annotations

import dataclasses
from typing import Any, Literal

from mbrl_gym.common.config import JsonConfig
from mbrl_gym.envs.task_spec import parse_task_name

# The model that plans with the simulator itself, wherever a model is named by a string (``EvaluationConfig.model``,
# ``Variant.model``, ``--model``): every other value names a learned model (a path or a kind).
TRUE_MODEL = "true"

Precision = Literal["fp32", "bf16"]

# PlannerConfig fields added after configs were first recorded, with the value those records planned with.
_ADDED_FIELDS: dict[str, Any] = {"precision": "fp32", "uncertainty_penalty": 0.0, "discount": 1.0, "reward_options": {}}


@dataclasses.dataclass(frozen=True)
class PlannerConfig(JsonConfig):
    """CEM-MPC settings. Times are in seconds; the plan is interpolated at the dynamics' own step.

    Attributes:
        horizon_s: planning horizon.
        point_dt: spacing of the plan's control points (actions are linear between them).
        n_particles: sampled action sequences per iteration.
        n_iterations: CEM iterations per replan (the paper: 1).
        noise_std: exploration noise sigma, as a fraction of the action half-range.
        noise_beta: colour of the noise along time, power ~ 1/f^beta (0: white).
        argmax: execute the best sampled sequence (True, the paper) or the final elite mean.
        elite_fraction: share of particles that refit the sampling distribution between iterations.
        keep_mean: include the warm-started mean itself among the particles (never worse than it).
        replan_interval_s: seconds between replans; the plan is executed in between. The paper
            runs its environments at this control step. None: every control step.
        dynamics_dt: seconds per step of a true-model rollout (learned models step at their own
            dt). None: the environment's control step.
        precision: dtype of a learned model's network in the rollout: ``"fp32"`` (the default) or
            ``"bf16"`` (bfloat16 weight copies and activations; the state, the integrator, rewards
            and the CEM statistics stay float32). Pays only where the CPU has bf16 matmul units
            (AMX, AVX512-BF16) or on a GPU; the simulator accepts ``"fp32"`` only.
        uncertainty_penalty: lambda of the ensemble-disagreement term: a sequence scores the mean of
            its members' returns minus lambda times their standard deviation (over members, on the
            whole return). > 0 is pessimistic (prefers plans the members agree on), < 0 optimistic
            (seeks where they disagree, to explore); 0 (the paper) scores the mean alone. One member
            (the simulator) has no spread, so it changes nothing there.
        discount: gamma per dynamics step, in (0, 1]: a sequence of T dynamics steps returns
            ``sum_t gamma^t r_t + gamma^T V(x_T)`` (V the terminal value, if any). 1 (the paper) sums
            the rewards undiscounted; a learned terminal value needs the gamma it was trained with
            (``mbrl_gym.agents.value.check_value_matches``), or the plan's rewards and V are on
            different scales.
        reward_options: keyword options of the task's reward that the planner maximises
            (``envs.task_spec.task_reward``; each reward class's ``option_help`` lists its own, e.g.
            finger-spin's ``{"spin_velocity": 20.0}``, rad/s). Empty (the paper): the task's reward as it
            is. The environment's own rewards, and so every reported score, are unchanged.
    """

    horizon_s: float = 1.0
    point_dt: float = 0.05
    n_particles: int = 200
    n_iterations: int = 1
    noise_std: float = 0.5
    noise_beta: float = 2.0
    argmax: bool = True
    elite_fraction: float = 0.1
    keep_mean: bool = True
    replan_interval_s: float | None = None
    dynamics_dt: float | None = None
    precision: Precision = "fp32"
    uncertainty_penalty: float = 0.0
    discount: float = 1.0
    reward_options: dict[str, float] = dataclasses.field(default_factory=dict)

    def _validate(self) -> None:
        self._require_positive_seconds("horizon_s", "point_dt", "replan_interval_s", "dynamics_dt")
        if self.n_particles < 2:
            raise ValueError(f"PlannerConfig.n_particles must be >= 2, got {self.n_particles}")
        if self.n_iterations < 1:
            raise ValueError(f"PlannerConfig.n_iterations must be >= 1, got {self.n_iterations}")
        if not 0 < self.elite_fraction <= 1:
            raise ValueError(f"PlannerConfig.elite_fraction must be in (0, 1], got {self.elite_fraction}")
        if self.noise_std < 0:
            raise ValueError(f"PlannerConfig.noise_std must be >= 0, got {self.noise_std}")
        if not 0 < self.discount <= 1:
            raise ValueError(
                f"PlannerConfig.discount must be in (0, 1] (gamma per dynamics step; 1: undiscounted), got "
                f"{self.discount}; give the terminal value's own gamma, or 1 without one"
            )

    def to_dict(self) -> dict[str, Any]:
        """The fields as a dict; fields added later (``precision``, ``uncertainty_penalty``, ``discount``,
        ``reward_options``) only where they differ from their defaults, so the records and hashes of configs
        from before they existed (evaluation folders, experiment caches) still match."""
        fields = super().to_dict()
        for name, default in _ADDED_FIELDS.items():
            if fields[name] == default:
                del fields[name]
        return fields

    @property
    def n_elites(self) -> int:
        return max(1, round(self.elite_fraction * self.n_particles))


# Table 1 of the paper ("Model Predictive Control Parameters"). Control points are given there as
# spacing / count over the horizon; the dynamics step is the horizon divided by its step count.
_WALKER = PlannerConfig(
    horizon_s=0.5,
    point_dt=1 / 20,
    n_particles=200,
    noise_std=1.0,
    noise_beta=2.0,
    replan_interval_s=0.01,
    dynamics_dt=0.01,
)
PAPER_PRESETS: dict[str, PlannerConfig] = {
    "cartpole-swingup": PlannerConfig(
        horizon_s=1.25,
        point_dt=1 / 50,
        n_particles=200,
        noise_std=0.5,
        noise_beta=2.0,
        replan_interval_s=0.01,
        dynamics_dt=0.01,
    ),
    "finger-spin": PlannerConfig(
        horizon_s=0.25,
        point_dt=1 / 75,
        n_particles=500,
        noise_std=1.0,
        noise_beta=3.0,
        replan_interval_s=0.01,
        dynamics_dt=0.01,
    ),
    "ball_in_cup-catch": PlannerConfig(
        horizon_s=0.75,
        point_dt=1 / 25,
        n_particles=200,
        noise_std=0.5,
        noise_beta=3.0,
        replan_interval_s=0.01,
        dynamics_dt=0.04,
    ),
    "walker-stand": _WALKER,
    "walker-walk": _WALKER,
    "walker-run": _WALKER,
    "humanoid-stand": PlannerConfig(
        horizon_s=0.5,
        point_dt=1 / 50,
        n_particles=500,
        noise_std=0.75,
        noise_beta=1.5,
        replan_interval_s=1 / 50,
        dynamics_dt=0.01,
    ),
}


def planner_preset(task: str, **overrides) -> PlannerConfig:
    """The paper's Table 1 planner settings for ``task`` (a generic default for other tasks),
    with any field overridden, e.g. ``planner_preset("walker-walk", n_particles=100)``."""
    domain, name = parse_task_name(task)
    config = PAPER_PRESETS.get(f"{domain}-{name}", PlannerConfig())
    return config.replace(**overrides) if overrides else config
