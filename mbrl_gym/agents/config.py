"""What an ``MPCAgent`` does each round (``AgentConfig``): its data, model, training and planner, by round."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from mbrl_gym.agents.value import ValueConfig
from mbrl_gym.common.config import JsonConfig
from mbrl_gym.envs.task_spec import get_task_spec, parse_task_name
from mbrl_gym.models.config import ModelConfig, TrainingConfig, model_preset
from mbrl_gym.planning.config import PlannerConfig, planner_preset


@dataclass(frozen=True)
class AgentConfig(JsonConfig):
    """What an ``MPCAgent`` does each round. Unset parts take the task's Table 1 settings.

    Attributes:
        task: the suite task, e.g. ``"cartpole-swingup"``.
        initial_episodes: random-action episodes before the first model; with an initial dataset none are run.
        initial_noise_beta: the colour of those episodes' actions along time. 0 (the default) draws every
            step uniformly within the bounds (white noise); beta > 0 draws 1/f^beta Gaussian noise along the
            episode (iCEM's colored noise, as the planner samples) with the uniform draw's per-step variance,
            clipped to the bounds, so the system moves in sweeps rather than jitters and one episode covers
            far more of its states. Measured on reacher-hard (10 s, 3 seeds): white noise kept the wrist
            within one side of its range and reached a joint limit in one episode of three; beta = 2 swept
            the wrist to both limits and the shoulder over whole turns in each (the loop's scores did not
            rise measurably with it over three seeds: docs/results.md).
        episodes_per_round: MPC episodes between two trainings.
        updates_per_round: most gradient updates per round's training (``training.patience`` may stop it
            earlier).
        warm_start: each round continues from the previous round's weights (True), or trains a fresh
            ensemble from scratch (False, the default: on cartpole-swingup a warm-started ensemble stayed at
            0.066 validation trajectory MSE where a fresh one on the same data reached 0.025; docs/results.md).
        validation_block_s: the validation set is every ``validation_every``-th block of this many seconds
            of every episode (``Trajectories.holdout_blocks``).
        validation_every: one in how many blocks is held out; 0 holds out nothing: every round trains on all
            its data for ``updates_per_round`` updates and keeps the final weights (the training config then
            needs ``keep="last"`` and no patience; the default one gets them), and the validation metrics the
            trainer logs are measured on the training data. Either way each round also reports
            ``newest_trajectory_mse``: the previous model's error on the episodes it just planned, data it
            never trained on.
        model: the ensemble; default Table 1's deterministic model of the task.
        clip_position_limits: the model clips its predictions of the task's limited-joint positions to their
            ranges (``TaskSpec.position_limits``, ``ModelConfig.position_limits``: cartpole's cart, reacher's
            wrist), so the planner cannot plan through a limit the network has not learnt. Off by default (the
            paper's models); an error for a task with no such joint observed.
        project_unit_pairs: the model keeps its predictions of each angle observed as a (cosine, sine) pair on
            the unit circle (``TaskSpec.unit_pairs``, ``ModelConfig.unit_pairs``: cartpole's pole, the walker's
            orientations), where an unconstrained network drifts off it over a long plan. Off by default (the
            paper's models); an error for a task that observes no such pair.
        training: each round's optimisation; default Table 1's with the multi-step horizon capped at 5
            (the loop retrains every round: H = 5 costs a quarter of cartpole's H = 20, and the paper's
            ablation finds H of 3-5 best), validated every 500 updates and stopped after 2 validations
            without improvement (the budget then follows the data: more data, later best). Its ``n_updates``
            is replaced by ``updates_per_round`` and its seed by one drawn per round.
        planner: the MPC; default Table 1's planner of the task.
        value: a learned terminal value (lecture notes 3.4), or None (the default, the paper: none). Each round
            after the model it is fitted on all the data by TD(lambda) with the task's reward at the model step
            (``agents.value.fit_value``; ``n_updates`` per round, continuing from the previous round's value,
            its seed drawn per round), and the planner adds its discounted value of every plan's last predicted
            state to the plan's return, summing the rewards with the value's discount. Meant for a planner
            shorter than Table 1's (``planner_preset(task, horizon_s=0.5)``): the value stands in for the rest.
            Measured on cartpole-swingup from scratch (0.5 s + V, 3 seeds): half the replan time, but no faster
            learning (780.5 at the 8th episode against 762.6 without; behind in episodes 4-7, where V, the
            value of a policy that has not yet balanced the pole, misleads the short plan; docs/results.md).
        own_data_fraction: for an agent started from a dataset (``MPCAgent(init_dataset=...)``), the share of
            every training batch drawn from the agent's own episodes, the rest from the dataset's
            (``models.data.MixedWindowSampler``). None (the default) draws every window alike, so 10 s of
            the agent's own beside a 100-episode dataset is 1% of the training: the model hardly learns the
            states its plans reach. Rounds before the agent has its own episodes train on the dataset alone.
        uncertainty_penalty_by_round: the planner's ``uncertainty_penalty`` in the MPC rounds 1, 2, ...
            (e.g. ``(-0.5, -0.5)``: optimistic exploration in the first two); later rounds use the
            planner's own.
        control_dt: the environment's control step, seconds; default the planner's replan interval.
        time_limit_s: episode length, seconds; default dm_control's.
        seed: every seed of the run (episodes, planners, trainings) is drawn from it.
    """

    task: str
    initial_episodes: int = 1
    initial_noise_beta: float = 0.0
    episodes_per_round: int = 1
    updates_per_round: int = 4000
    warm_start: bool = False
    validation_block_s: float = 1.0
    validation_every: int = 5
    model: ModelConfig | None = None
    clip_position_limits: bool = False
    project_unit_pairs: bool = False
    training: TrainingConfig | None = None
    planner: PlannerConfig | None = None
    value: ValueConfig | None = None
    uncertainty_penalty_by_round: tuple[float, ...] = ()
    own_data_fraction: float | None = None
    control_dt: float | None = None
    time_limit_s: float | None = None
    seed: int = 0

    def _validate(self) -> None:
        parse_task_name(self.task)  # names an unknown task with the known ones
        if self.clip_position_limits:
            get_task_spec(self.task).require_position_limits("AgentConfig.clip_position_limits")
        if self.project_unit_pairs:
            get_task_spec(self.task).require_unit_pairs("AgentConfig.project_unit_pairs")
        for name in ("episodes_per_round", "updates_per_round"):
            if getattr(self, name) < 1:
                raise ValueError(f"AgentConfig.{name} must be >= 1, got {getattr(self, name)}")
        if self.initial_episodes < 0:
            raise ValueError(f"AgentConfig.initial_episodes must be >= 0, got {self.initial_episodes}")
        if self.initial_noise_beta < 0:
            raise ValueError(
                f"AgentConfig.initial_noise_beta must be >= 0 (0: white noise), got {self.initial_noise_beta}"
            )
        if self.validation_every < 2 and self.validation_every != 0:
            raise ValueError(
                f"AgentConfig.validation_every must be >= 2 blocks, or 0 to hold none out, got {self.validation_every}"
            )
        if self.validation_every == 0 and self.training is not None:
            keep, patience = self.training.keep, self.training.patience
            if keep != "last" or patience is not None:
                raise ValueError(
                    "AgentConfig.validation_every = 0 holds out no data, so there is no validation to choose a model "
                    f"or stop by: give a training config with keep='last' and patience=None (got keep={keep!r}, "
                    f"patience={patience})"
                )
        fraction = self.own_data_fraction
        if fraction is not None and not 0 < fraction < 1:
            raise ValueError(
                f"AgentConfig.own_data_fraction is a share of each batch, strictly between 0 and 1, got {fraction} "
                "(None: every window alike)"
            )
        self._require_positive_seconds("validation_block_s", "control_dt", "time_limit_s")
        if self.seed < 0:
            raise ValueError(f"AgentConfig.seed must be >= 0, got {self.seed}")

    def to_dict(self) -> dict[str, Any]:
        """The fields as a dict; ``initial_noise_beta`` only where it is not 0, ``value`` where it is set,
        ``clip_position_limits`` and ``project_unit_pairs`` where they are True, ``own_data_fraction`` where
        it is set, and the model's ``angle_dims``,
        ``position_limits`` and ``unit_pairs`` only where they are not empty (they came later), so the folders of
        runs made before them still resume."""
        fields = super().to_dict()
        if fields["initial_noise_beta"] == 0:
            del fields["initial_noise_beta"]
        for optional in ("value", "own_data_fraction"):
            if fields[optional] is None:
                del fields[optional]
        for flag in ("clip_position_limits", "project_unit_pairs"):
            if not fields[flag]:
                del fields[flag]
        if self.model is not None:
            fields["model"] = self.model.to_dict()
        return fields

    def resolved(self, control_dt: float | None = None) -> AgentConfig:
        """This config with the model, training and planner filled in from the task's presets; a task
        without a Table 1 model steps its model at the environment's ``control_dt`` (where given)."""
        from mbrl_gym.models.config import MODEL_PRESETS

        model, training = model_preset(self.task, "deterministic")
        if get_task_spec(self.task).name not in MODEL_PRESETS and control_dt is not None:
            model = model.replace(dt=control_dt)
        if self.training is None:
            training = training.replace(
                multi_step_horizon=min(training.multi_step_horizon, 5), eval_every=500, patience=2
            )
            if self.validation_every == 0:
                training = training.replace(patience=None, keep="last")
        spec = get_task_spec(self.task)
        if self.model is None and self.clip_position_limits:
            model = model.replace(position_limits=spec.require_position_limits("AgentConfig.clip_position_limits"))
        if self.model is None and self.project_unit_pairs:
            model = model.replace(unit_pairs=spec.require_unit_pairs("AgentConfig.project_unit_pairs"))
        return self.replace(
            model=model if self.model is None else self.model,
            training=(training if self.training is None else self.training).replace(n_updates=self.updates_per_round),
            planner=planner_preset(self.task) if self.planner is None else self.planner,
        )

    def with_time_step(self, step_s: float) -> AgentConfig:
        """This config, resolved, with the environment's control step, the planner's replan interval and
        rollout step and the model's step all ``step_s`` seconds. On cartpole-swingup 0.02 s (Table 1:
        0.01 s) halves both the replans per episode and the model steps per planning horizon."""
        resolved = self.resolved()
        assert resolved.model is not None and resolved.planner is not None
        return resolved.replace(
            control_dt=step_s,
            model=resolved.model.replace(dt=step_s),
            planner=resolved.planner.replace(replan_interval_s=step_s, dynamics_dt=step_s),
        )

    def planner_for_round(self, mpc_round: int) -> PlannerConfig:
        """The planner of MPC round ``mpc_round`` (1 is the first with a model)."""
        assert self.planner is not None, "resolve the config first"
        schedule = self.uncertainty_penalty_by_round
        if 1 <= mpc_round <= len(schedule):
            return self.planner.replace(uncertainty_penalty=schedule[mpc_round - 1])
        return self.planner
