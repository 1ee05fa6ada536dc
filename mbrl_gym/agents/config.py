"""The agents' configs: what an ``MPCAgent`` does each round (``AgentConfig``: its data, model, training and
planner, by round), and how a teacher is distilled into a student (``DistillConfig``)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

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


@dataclass(frozen=True)
class DistillConfig(JsonConfig):
    """How a teacher is distilled (defaults sized for cartpole-swingup at a 0.01 s control step).

    The cost of a run is the teacher's: every collected step is one teacher ``predict``, about 0.15 s
    for the Table 1 cartpole planner on a learned model (0.2-0.25 s on a busy 2-core machine), so a
    1000-step episode is ~2.5-4 min. The defaults label 2800 states, ~10-13 min: 2 whole teacher episodes
    (swing-up and balance) for the first fit, then 2 DAgger iterations of one 4 s episode; fitting and
    scoring 4 candidates per iteration add ~5 min. Measured on cartpole-swingup with a learned-model MPC
    teacher (docs in the fields below): a student's score depends more on its seed than on anything else
    (the students are bimodal, teacher-level or failing), so candidates are ranked in the env; the DAgger
    iterations of three runs (4 whole episodes; 10 of 4 s; 2 of 4 s) scored below the BC student they started
    from (the teacher's labels on the students' states were 41-58% saturated at the bounds, against 6% on its
    own, and uncorrelated with the students' actions: the learned model is off its data there), so
    the defaults spend little teacher time on them, and ``keep="best"`` returns the BC student where they
    do not help.

    Attributes:
        iterations: DAgger iterations after the first (behaviour-cloning) fit; 0 is plain BC.
        bc_episodes: teacher-driven episodes labelled for the first fit (iteration 0) where ``distill``
            gets no ``initial`` data.
        episodes_per_iteration: episodes collected (and labelled by the teacher) per DAgger iteration.
        epochs: passes over the aggregated data per fit. The student is warm-started from the previous
            iteration's, so later fits refine; the updates per fit grow with the data (a fixed count would
            leave the later, larger datasets underfitted). 200: the best of 4 BC students scored 764 at 100
            epochs and 861 at 200 on the same states (the training MSE plateaus near 0.025-0.04, the CEM's own
            jitter); ~25 s per fit of 2000 states on one core.
        batch_size: states per gradient step.
        learning_rate: Adam's step size, kept across iterations (as is Adam's state).
        hidden_sizes: the student MLP's hidden layer widths (ReLU, SB3's TD3 actor); 256 x 256 predicts in
            well under a millisecond.
        beta0: probability that the teacher's action is executed at a step of DAgger iteration 1, mixed per
            step (the classic beta * teacher + (1 - beta) * student); iteration 0 is the teacher alone
            (beta = 1). Half teacher at first keeps the first student's episodes near the swing-up the
            teacher does, where labels matter most, while half the decisions already expose the student's
            own drift.
        beta_decay: beta of iteration i >= 1 is ``beta0 * beta_decay ** (i - 1)`` (0.5: 0.5, 0.25, 0.125,
            ...), so the last iterations label nearly pure student trajectories (the states the distilled
            policy will meet).
        collect_steps: at most this many steps per DAgger episode (None: the env's whole episode; the BC
            episodes always run whole). On cartpole the students' errors are in the swing-up (they swung up 2-3 s
            later than the teacher, then balanced), so 4 s episodes spend the teacher's time where the
            corrections are. Their ``collected_scores`` cover those steps only.
        eval_episodes: student-only episodes after each fit, for the student's score per iteration (no
            teacher in them, so they cost only simulation, ~3 s each on cartpole). 5: one student's scores
            differed by up to 540 points between reset seeds in the first run, and ``keep="best"`` ranks by them.
        eval_seed: reset seed of the first evaluation episode (then ``eval_seed + 1``, ...), the same at
            every iteration so the scores compare.
        candidates: students fitted per iteration, the one with the best score kept (training goes on from it):
            candidate 0 continues from the previous iteration's, the others start from fresh weights. Fitting
            and scoring cost no teacher time. 4: cartpole's BC students on the same 2000 teacher states scored
            182 to 861 (means of 5 episodes) from student seed and epochs alone, each either teacher-level on
            nearly every episode or failing on nearly every one; the best of 4 was 764 at 100 epochs, 861 at 200.
            The ranking fits the evaluation seeds too: a run's kept student scored 825 on them and 506 on three
            other reset seeds (cartpole's swing-up outcome turns on tiny initial differences); more
            ``eval_episodes`` make it less so, at ~3 s each.
        keep: which iteration's student ``distill`` returns and saves as ``student.zip``: ``"best"``, the highest
            ``student_score`` (the later of equals), as DAgger's guarantee is for the best policy of the
            sequence, not the last (cartpole's students swing between iterations by hundreds of points);
            ``"last"``, the last. Training always continues from the last. Without ``eval_episodes``: the last.
        timing_observations: observations (the last collected episode's first ones) on which the student's
            and the teacher's ``predict`` are timed at the end; 0 skips the timing.
        teacher_noise: standard deviation of Gaussian noise added to the teacher's action wherever it is the one
            executed (every step of the BC episodes after ``clean_bc_episodes``, the ``beta`` share of DAgger's),
            in units of half the action range (the student's [-1, 1] scale), clipped to the bounds; the label stays
            the teacher's clean action (DART, Laskey et al. 2017). 0 (the default) executes the teacher's actions
            as they are. With noise the collected episodes' scores (``teacher_scores`` in the summary) are the
            noisy teacher's, not the teacher's.
        clean_bc_episodes: the first this-many BC episodes execute the teacher's actions without
            ``teacher_noise`` (the rest of ``bc_episodes`` carry it), so the first fit sees both the states the
            teacher itself visits and the perturbed states it recovers from. Measured on cartpole-swingup (the
            same teacher's labels, 4 student candidates, 10 held-out episodes): 2 clean episodes alone and 4 noisy
            ones alone each left students that failed 3 of 10 episodes (means 655 and 665), the 2 clean and the
            4 noisy together 827 and 828 (two student seeds, no episode below 822); but a run of 2 clean and 4
            other noisy episodes failed (363), and one of 10 episodes, 4 clean (``bc_episodes=10,
            clean_bc_episodes=4, teacher_noise=0.3, iterations=0``), scored 1.02x its teacher: the setting to
            start from on a new task. 0 (the default): all noisy.
        seed: seeds the student's initial weights, its minibatches, the beta coin flips, the teacher noise, the
            collection episodes' reset seeds (``seed + 1000 * iteration + episode``) and an ``MPCPolicy``
            teacher's sampling per episode.
    """

    iterations: int = 2
    bc_episodes: int = 2
    episodes_per_iteration: int = 1
    epochs: int = 200
    batch_size: int = 256
    learning_rate: float = 1e-3
    hidden_sizes: tuple[int, ...] = (256, 256)
    beta0: float = 0.5
    beta_decay: float = 0.5
    collect_steps: int | None = 400
    eval_episodes: int = 5
    eval_seed: int = 10_000
    timing_observations: int = 100
    candidates: int = 4
    keep: Literal["best", "last"] = "best"
    teacher_noise: float = 0.0
    clean_bc_episodes: int = 0
    seed: int = 0

    def _validate(self) -> None:
        name = type(self).__name__
        if self.teacher_noise < 0:
            raise ValueError(f"{name}.teacher_noise must be >= 0 (a standard deviation), got {self.teacher_noise}")
        for counted in ("iterations", "eval_episodes", "timing_observations", "bc_episodes", "clean_bc_episodes"):
            if getattr(self, counted) < 0:
                raise ValueError(f"{name}.{counted} must be >= 0, got {getattr(self, counted)}")
        if self.clean_bc_episodes > 0 and self.teacher_noise == 0:
            raise ValueError(
                f"{name}.clean_bc_episodes = {self.clean_bc_episodes} needs teacher_noise > 0 (without noise every "
                "episode is clean): set teacher_noise, or leave clean_bc_episodes at 0"
            )
        if self.clean_bc_episodes > self.bc_episodes:
            raise ValueError(
                f"{name}.clean_bc_episodes = {self.clean_bc_episodes} is more than bc_episodes = {self.bc_episodes}: "
                "it counts the first BC episodes that run without the teacher noise"
            )
        if self.collect_steps is not None and self.collect_steps < 1:
            raise ValueError(f"{name}.collect_steps must be >= 1 or None (whole episodes), got {self.collect_steps}")
        if self.candidates > 1 and self.eval_episodes == 0:
            raise ValueError(
                f"{name}.candidates = {self.candidates} needs eval_episodes >= 1 (candidates are ranked by their "
                "score); set candidates = 1 or give evaluation episodes"
            )
        for positive in ("episodes_per_iteration", "epochs", "batch_size", "candidates"):
            if getattr(self, positive) < 1:
                raise ValueError(f"{name}.{positive} must be >= 1, got {getattr(self, positive)}")
        if not self.learning_rate > 0:
            raise ValueError(f"{name}.learning_rate must be > 0, got {self.learning_rate}")
        if any(width < 1 for width in self.hidden_sizes):
            raise ValueError(f"{name}.hidden_sizes must be positive layer widths, got {self.hidden_sizes}")
        for probability in ("beta0", "beta_decay"):
            if not 0 <= getattr(self, probability) <= 1:
                raise ValueError(f"{name}.{probability} must be in [0, 1], got {getattr(self, probability)}")
        if self.seed < 0 or self.eval_seed < 0:
            raise ValueError(f"{name}.seed and {name}.eval_seed must be >= 0 (reset seeds), got {self.seed}")

    def to_dict(self) -> dict[str, Any]:
        """The fields as a dict; ``teacher_noise`` and ``clean_bc_episodes`` only where they are not 0 (they came
        later), so the folders of runs made before them still resume."""
        fields = super().to_dict()
        for later in ("teacher_noise", "clean_bc_episodes"):
            if fields[later] == 0:
                del fields[later]
        return fields

    def beta(self, iteration: int) -> float:
        """Probability that the teacher's action is executed at a step of ``iteration`` (0: BC, the teacher)."""
        return 1.0 if iteration == 0 else self.beta0 * self.beta_decay ** (iteration - 1)

    def episode_seed(self, iteration: int, episode: int) -> int:
        """The reset seed of collection episode ``episode`` of ``iteration``."""
        return self.seed + 1000 * iteration + episode
