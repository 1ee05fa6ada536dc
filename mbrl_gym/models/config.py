"""Model and training configuration, and the paper's Table 1 presets per task and model type."""

from __future__ import annotations

import dataclasses
from typing import Any, Literal

from mbrl_gym.common.config import JsonConfig
from mbrl_gym.envs.task_spec import get_task_spec, parse_task_name
from mbrl_gym.models.precision import Precision

ModelKind = Literal["deterministic", "stochastic"]
ACTIVATIONS = ("silu", "relu", "elu")


@dataclasses.dataclass(frozen=True)
class ModelConfig(JsonConfig):
    """The network: an ensemble of MLPs predicting x_{t+1} = x_t + dt * f(x_t, u_t).

    Attributes:
        kind: ``"deterministic"`` (predicts f) or ``"stochastic"`` (a diagonal Gaussian over f).
        hidden_sizes: widths of the hidden layers, e.g. ``(128, 128)``.
        activation: ``"silu"`` (Swish), ``"relu"`` or ``"elu"``.
        n_members: ensemble members E, trained from different initialisations and minibatches.
        dt: the model's time step in seconds (a whole multiple of the data's control step).
        sigma_min, sigma_max: bounds of the stochastic model's standard deviation, in units of
            the training targets' standard deviation (the targets are standardised).
        angle_dims: observation indices that are raw angles of unlimited hinges (radians, unbounded); the
            network reads each as its cosine (in the angle's place) and sine (appended after the
            observation), so every turn of the joint is the same input, while the model still predicts the
            raw angle's change. ``model_preset`` fills it from the task (``TaskSpec.angle_dims``).
        position_limits: ``(index, low, high)`` per observation entry that cannot leave ``[low, high]`` (a
            limited joint's position, in its unit): every predicted step is clipped to it, so a planner cannot
            plan through the joint's limit where the network extrapolates past it. Empty by default (the
            paper's models); ``TaskSpec.position_limits`` has a task's joints (``mbrl-gym learn
            --clip-limits``).
        unit_pairs: ``(i, j)`` per pair of observation entries that are one angle's cosine and sine (cartpole's
            pole, the walker's body orientations): every predicted step is projected back onto the unit circle,
            so a rollout cannot drift to a cosine above 1 or a pole that shrinks. Empty by default (the paper's
            models); ``TaskSpec.unit_pairs`` has a task's pairs (``mbrl-gym learn --unit-pairs``).
    """

    kind: ModelKind = "deterministic"
    hidden_sizes: tuple[int, ...] = (128, 128)
    activation: str = "silu"
    n_members: int = 5
    dt: float = 0.01
    sigma_min: float = 1e-3
    sigma_max: float = 1.0
    angle_dims: tuple[int, ...] = ()
    position_limits: tuple[tuple[int, float, float], ...] = ()
    unit_pairs: tuple[tuple[int, int], ...] = ()

    def _validate(self) -> None:
        # kind is a Literal: the base class has checked it against ModelKind's values.
        if self.activation not in ACTIVATIONS:
            raise ValueError(f"ModelConfig.activation must be one of {ACTIVATIONS}, got {self.activation!r}")
        if self.n_members < 1:
            raise ValueError(f"ModelConfig.n_members must be >= 1, got {self.n_members}")
        if not self.hidden_sizes or min(self.hidden_sizes) < 1:
            raise ValueError(
                f"ModelConfig.hidden_sizes must list at least one layer width, each >= 1, got {self.hidden_sizes}"
            )
        if not self.dt > 0:
            raise ValueError(f"ModelConfig.dt must be a positive number of seconds, got {self.dt!r}")
        if not 0 < self.sigma_min < self.sigma_max:
            raise ValueError(
                f"ModelConfig needs 0 < sigma_min < sigma_max, got sigma_min={self.sigma_min}, "
                f"sigma_max={self.sigma_max}"
            )
        if any(i < 0 for i in self.angle_dims) or len(set(self.angle_dims)) != len(self.angle_dims):
            raise ValueError(f"ModelConfig.angle_dims must be distinct indices >= 0, got {self.angle_dims}")
        indices = [index for index, _, _ in self.position_limits]
        if any(i < 0 for i in indices) or len(set(indices)) != len(indices):
            raise ValueError(f"ModelConfig.position_limits must name distinct indices >= 0, got {self.position_limits}")
        for index, low, high in self.position_limits:
            if not low < high:
                raise ValueError(f"ModelConfig.position_limits: entry {index} needs low < high, got [{low}, {high}]")
        if set(indices) & set(self.angle_dims):
            raise ValueError(
                f"ModelConfig: entries {sorted(set(indices) & set(self.angle_dims))} are in both angle_dims "
                "(unlimited hinges) and position_limits (limited joints); a joint is one or the other"
            )
        paired = [index for pair in self.unit_pairs for index in pair]
        if (
            any(len(pair) != 2 for pair in self.unit_pairs)
            or any(i < 0 for i in paired)
            or len(set(paired)) != len(paired)
        ):
            raise ValueError(
                f"ModelConfig.unit_pairs must be (cosine, sine) pairs of distinct indices >= 0, got {self.unit_pairs}"
            )
        if set(paired) & (set(indices) | set(self.angle_dims)):
            raise ValueError(
                f"ModelConfig: entries {sorted(set(paired) & (set(indices) | set(self.angle_dims)))} are in "
                "unit_pairs (an angle's cosine and sine) and in angle_dims or position_limits (raw positions)"
            )

    def to_dict(self) -> dict[str, Any]:
        """The fields as a dict; ``angle_dims``, ``position_limits`` and ``unit_pairs`` only where they are not
        empty (they came later), so the records of configs from before them (agent and model folders) still match."""
        fields = super().to_dict()
        for name in ("angle_dims", "position_limits", "unit_pairs"):
            if not fields[name]:
                del fields[name]
        return fields


@dataclasses.dataclass(frozen=True)
class TrainingConfig(JsonConfig):
    """How a model is fitted.

    Attributes:
        learning_rate: Adam's step size.
        batch_size: windows per member per update (each member draws its own, with replacement).
        multi_step_horizon: H of the multi-step loss (deterministic models; 1 is the 1-step loss).
        horizon_schedule: ``"constant"``, or ``"linear"`` to grow H from 1 to ``multi_step_horizon``
            over ``schedule_steps`` updates (the paper's 7.4 ablation).
        schedule_steps: updates over which the linear schedule reaches H (default: all of them).
        input_noise: lambda: inputs get ``lambda * L_D @ omega`` added, L_D the Cholesky factor of
            the data covariance, omega standard normal (the paper's 4.5).
        n_updates: gradient updates in total.
        eval_every: updates between validations (and checkpoints).
        weight_decay: Adam's L2 penalty.
        grad_clip: maximum gradient norm (0 disables).
        trajectory_horizon_s: length of the open-loop test trajectories of the main MSE, seconds.
        seed: seeds initialisation and minibatches.
        device: ``"auto"`` (CUDA when present), ``"cpu"`` or ``"cuda"``.
        precision: the arithmetic of the updates: ``"fp32"``; ``"bf16"`` (matrix products in bfloat16
            under autocast, fp32 weights, optimiser state and loss; pays only where the device has
            native bf16: a CUDA GPU, a CPU with AMX or AVX512-BF16); ``"auto"`` (bf16 where the device
            has it and the network is wide enough to pay, ``models.precision.resolve_precision``).
            Validation, metrics and saved models are fp32 whatever it is.
        fused_update: Adam as one fused kernel per update instead of a loop over the parameters (the
            same algorithm, deterministic with a seed; rounding differs in the last bits).
        patience: stop early after this many validations in a row without a better test trajectory
            MSE (None: run all ``n_updates``). The best model is kept either way.
        keep: the model a training returns and saves: ``"best"``, the validation with the lowest test
            trajectory MSE, or ``"last"``, the final weights (validations then only measure; no
            ``patience``). For where a held-out MSE is a poor guide to the planner's reward (the paper
            finds it one) or the test set is small.
        warmup_updates: the learning rate ramps linearly from ``learning_rate / warmup_updates`` to
            ``learning_rate`` over the first this many updates (0: full rate from the first). For a warm
            start: a fresh Adam's first steps move every weight by about ``learning_rate`` whatever its
            gradient's size, which lifts a trained model's error for its first updates (measured on a
            finger model: +9% after 2 updates, back within the minibatch noise by update 100).
        weight_averaging: validate, keep and return an exponential moving average of the weights instead of
            the last update's, ``average <- weight_averaging * average + (1 - weight_averaging) * weights``
            after every update (0: the weights themselves; 0.99 averages over about the last 100 updates).
            Minibatch noise moves the raw weights' held-out error by a few percent from one validation to
            the next; the average smooths it, so the best validation picks less by chance.
    """

    learning_rate: float = 5e-4
    batch_size: int = 256
    multi_step_horizon: int = 1
    horizon_schedule: str = "constant"
    schedule_steps: int | None = None
    input_noise: float = 0.0
    n_updates: int = 20000
    eval_every: int = 1000
    weight_decay: float = 0.0
    grad_clip: float = 10.0
    trajectory_horizon_s: float = 0.5
    seed: int = 0
    device: str = "auto"
    precision: Precision = "fp32"
    fused_update: bool = False
    patience: int | None = None
    keep: Literal["best", "last"] = "best"
    warmup_updates: int = 0
    weight_averaging: float = 0.0

    def _validate(self) -> None:
        if self.keep == "last" and self.patience is not None:
            raise ValueError(
                "TrainingConfig.patience stops at the best validation, keep='last' keeps the final weights: "
                f"set patience=None with keep='last' (got patience={self.patience})"
            )
        if self.patience is not None and self.patience < 1:
            raise ValueError(f"TrainingConfig.patience must be >= 1 validations or None, got {self.patience}")
        if self.multi_step_horizon < 1:
            raise ValueError(f"TrainingConfig.multi_step_horizon must be >= 1, got {self.multi_step_horizon}")
        if self.horizon_schedule not in ("constant", "linear"):
            raise ValueError(
                f"TrainingConfig.horizon_schedule must be 'constant' or 'linear', got {self.horizon_schedule!r}"
            )
        for name in ("batch_size", "n_updates", "eval_every"):
            if getattr(self, name) < 1:
                raise ValueError(f"TrainingConfig.{name} must be >= 1, got {getattr(self, name)}")
        if self.schedule_steps is not None and self.schedule_steps < 1:
            raise ValueError(
                f"TrainingConfig.schedule_steps must be >= 1 (None: all updates), got {self.schedule_steps}"
            )
        if not self.learning_rate > 0:
            raise ValueError(f"TrainingConfig.learning_rate must be > 0, got {self.learning_rate}")
        for name in ("input_noise", "weight_decay", "grad_clip"):
            if getattr(self, name) < 0:
                raise ValueError(f"TrainingConfig.{name} must be >= 0, got {getattr(self, name)}")
        if not self.trajectory_horizon_s > 0:
            horizon = self.trajectory_horizon_s
            raise ValueError(f"TrainingConfig.trajectory_horizon_s must be a positive number of seconds, got {horizon}")
        if self.seed < 0:
            raise ValueError(f"TrainingConfig.seed must be >= 0, got {self.seed}")
        if self.warmup_updates < 0:
            raise ValueError(f"TrainingConfig.warmup_updates must be >= 0 (0: no warm-up), got {self.warmup_updates}")
        if not 0 <= self.weight_averaging < 1:
            raise ValueError(
                "TrainingConfig.weight_averaging is the moving average's decay per update, in [0, 1) (0: no "
                f"averaging; 0.99: about the last 100 updates), got {self.weight_averaging}"
            )

    def to_dict(self) -> dict[str, Any]:
        """The fields as a dict; ``keep``, ``warmup_updates`` and ``weight_averaging`` only where they are not
        their defaults (they came later), so the records of configs from before they existed (agent and
        training folders) still match."""
        fields = super().to_dict()
        for name, default in (("keep", "best"), ("warmup_updates", 0), ("weight_averaging", 0.0)):
            if fields[name] == default:
                del fields[name]
        return fields

    def learning_rate_at(self, update: int) -> float:
        """Adam's step size for update ``update`` (0-based): the linear warm-up, then ``learning_rate``."""
        if update >= self.warmup_updates:
            return self.learning_rate
        return self.learning_rate * (update + 1) / self.warmup_updates

    def horizon_at(self, update: int) -> int:
        """The multi-step horizon used at update ``update`` (0-based)."""
        if self.horizon_schedule == "constant" or self.multi_step_horizon == 1:
            return self.multi_step_horizon
        span = self.n_updates if self.schedule_steps is None else self.schedule_steps
        return min(self.multi_step_horizon, 1 + int(update * self.multi_step_horizon / max(1, span)))


def _preset(kind, dt, hidden, activation, lr, batch, horizon, noise):
    model = ModelConfig(kind=kind, hidden_sizes=hidden, activation=activation, n_members=5, dt=dt)
    training = TrainingConfig(learning_rate=lr, batch_size=batch, multi_step_horizon=horizon, input_noise=noise)
    return model, training


# Table 1 of the paper, "Deep Network Parameters" (Swish = SiLU). Walker stand/run reuse walk's.
_WALKER = {
    "deterministic": _preset("deterministic", 0.01, (256,) * 3, "silu", 5e-4, 512, 5, 0.0),
    "stochastic": _preset("stochastic", 0.025, (512,) * 3, "elu", 1e-4, 128, 1, 5e-2),
}
MODEL_PRESETS: dict[str, dict[str, tuple[ModelConfig, TrainingConfig]]] = {
    "cartpole-swingup": {
        "deterministic": _preset("deterministic", 0.01, (128, 128), "silu", 5e-4, 256, 20, 0.0),
        "stochastic": _preset("stochastic", 0.01, (256,) * 3, "relu", 1e-4, 64, 1, 1e-3),
    },
    "finger-spin": {
        "deterministic": _preset("deterministic", 0.01, (512,) * 4, "silu", 5e-4, 512, 5, 1e-2),
        "stochastic": _preset("stochastic", 0.01, (512,) * 2, "elu", 5e-4, 512, 1, 1e-3),
    },
    "ball_in_cup-catch": {
        "deterministic": _preset("deterministic", 0.04, (512,) * 2, "relu", 5e-4, 128, 3, 5e-3),
        "stochastic": _preset("stochastic", 0.04, (512,) * 3, "silu", 5e-4, 128, 1, 5e-2),
    },
    "walker-stand": _WALKER,
    "walker-walk": _WALKER,
    "walker-run": _WALKER,
    "humanoid-stand": {
        "deterministic": _preset("deterministic", 0.02, (512,) * 3, "elu", 1e-4, 256, 5, 1e-3),
        "stochastic": _preset("stochastic", 0.025, (512,) * 4, "elu", 1e-4, 128, 1, 1e-3),
    },
}


def model_preset(task: str, kind: ModelKind = "deterministic") -> tuple[ModelConfig, TrainingConfig]:
    """Table 1's model and training settings for ``task`` and ``kind`` (generic defaults elsewhere), the model
    reading the task's unlimited-hinge angles as (cos, sin) (``ModelConfig.angle_dims``)."""
    domain, name = parse_task_name(task)
    if kind not in ("deterministic", "stochastic"):
        raise ValueError(f"kind must be 'deterministic' or 'stochastic', got {kind!r}")
    presets = MODEL_PRESETS.get(f"{domain}-{name}")
    if presets is None:
        model, training = ModelConfig(kind=kind), TrainingConfig(multi_step_horizon=5 if kind == "deterministic" else 1)
    else:
        model, training = presets[kind]
    angles = get_task_spec(task).angle_dims
    return (model.replace(angle_dims=angles) if angles else model), training
