import numpy as np
import pytest
import torch

from mbrl_gym.data.episode import Episode
from mbrl_gym.data.loader import DatasetInfo, EpisodeDataset
from mbrl_gym.envs import make_dmc_env
from mbrl_gym.evaluation.ranking import rank_plans, spearman
from mbrl_gym.planning import planner_preset
from mbrl_gym.planning.dynamics import Dynamics, Rollout
from mbrl_gym.planning.simulator import SimulatorDynamics

TASK = "cartpole-swingup"
CONFIG = planner_preset(TASK, n_particles=24, horizon_s=0.2, point_dt=0.05)


def random_dataset(task=TASK, n_episodes=2, steps=30, with_states=True, dt=0.01, constant=False) -> EpisodeDataset:
    """Random-action episodes at ``dt`` with the simulator state of every observation (``constant``: one random
    action held for each whole episode)."""
    env = make_dmc_env(task, control_timestep=dt)
    rng = np.random.default_rng(0)
    episodes = []
    for i in range(n_episodes):
        obs, _ = env.reset(seed=i)
        observations, states, actions, rewards = [obs], [env.get_state()], [], []
        held = rng.uniform(-1, 1, env.action_space.shape).astype(np.float32)
        for _ in range(steps):
            action = held if constant else rng.uniform(-1, 1, env.action_space.shape).astype(np.float32)
            obs, reward, *_ = env.step(action)
            observations.append(obs), states.append(env.get_state()), actions.append(action), rewards.append(reward)
        episodes.append(
            Episode(
                np.array(observations),
                np.array(actions),
                np.array(rewards),
                np.zeros(steps, bool),
                np.zeros(steps, bool),
                infos={"state": np.array(states)} if with_states else {},
                id=i,
            )
        )
    spec = env.spec_task
    env.close()
    info = DatasetInfo("test/random-v0", None, task, None, spec.obs_dim, spec.action_dim, dt, spec.physics_dt)
    return EpisodeDataset(episodes, info)


class ReplayedSimulator(Dynamics):
    """A 'model' that is the simulator itself, found from the observation (the dataset's states by
    observation), optionally with its rewards negated: the orderings rank_plans must recover exactly."""

    def __init__(self, dataset: EpisodeDataset, sign: float = 1.0, dt: float | None = None, reward_options=None):
        self.env = make_dmc_env(dataset.info.task, control_timestep=dataset.info.control_dt)
        self.env.reset(seed=0)
        self.simulator = SimulatorDynamics(self.env, dt=dt, n_threads=1, reward_options=reward_options)
        self.action_substeps = round(self.simulator.dt / dataset.info.control_dt)
        self.states = {ep.observations[t].tobytes(): ep.states[t] for ep in dataset for t in range(len(ep))}
        self.sign = sign
        self.task = dataset.info.task
        self.dt, self.reward = self.simulator.dt, self.simulator.reward
        self.obs_dim, self.action_dim = self.simulator.obs_dim, self.simulator.action_dim
        self.action_low, self.action_high = self.simulator.action_low, self.simulator.action_high

    def start_state(self, observation):
        return self.states[np.asarray(observation, np.float32).tobytes()]

    def rollout(self, start, actions):
        self.env.set_state(start)
        truth = self.simulator.rollout(self.env.get_state(), actions)
        return Rollout(truth.observations, self.sign * truth.rewards, truth.valid)


def test_a_coarser_model_step_is_compared_at_its_own_times():
    # Constant plans (no noise): a simulator stepping 0.03 s at a time predicts exactly what the 0.01 s
    # simulator observes every third step, so its error on the candidates is zero only if the times line up;
    # 0.2 s is not a whole number of its steps, and the last one, past the simulator's horizon, is left out.
    data = random_dataset()
    still = planner_preset(TASK, n_particles=4, horizon_s=0.2, point_dt=0.1, noise_std=0.0)
    report = rank_plans(ReplayedSimulator(data, dt=0.03), data, still, n_states=2, n_threads=1)
    for row in report.states:
        assert row.candidate_mse == pytest.approx(0.0, abs=1e-9)
        assert row.candidate_mse_last == pytest.approx(0.0, abs=1e-9)
        assert np.isnan(row.spearman)  # every candidate the same plan


def test_candidates_around_the_taken_actions_start_from_what_the_episode_did():
    # Each episode holds one action throughout, so the plan of the actions taken next is that action at every
    # control point, and the simulator stepping it from a recorded state earns the rewards the episode recorded
    # over the horizon (dm_control's reward; cartpole's planner reward is exact).
    data = random_dataset(steps=60, constant=True)
    horizon = round(CONFIG.horizon_s / data.info.control_dt)
    report = rank_plans(ReplayedSimulator(data), data, CONFIG, n_states=8, n_threads=1, around="taken")
    inside = [row for row in report.states if row.step + horizon <= 60]
    assert inside
    for row in inside:
        recorded = data.episodes[row.episode].rewards[row.step : row.step + horizon]
        assert row.true_centre == pytest.approx(float(np.mean(recorded)), abs=1e-6)
        assert row.spearman == pytest.approx(1.0) and row.true_best >= row.true_centre
    # Around the middle the centre is the zero plan, which the held actions are not.
    middle = rank_plans(ReplayedSimulator(data), data, CONFIG, n_states=8, n_threads=1)
    assert [r.step for r in middle.states] == [r.step for r in report.states]
    assert any(abs(a.true_centre - b.true_centre) > 1e-3 for a, b in zip(middle.states, report.states, strict=True))
    unkept = rank_plans(ReplayedSimulator(data), data, CONFIG.replace(keep_mean=False), n_states=2, n_threads=1)
    assert all(np.isnan(row.true_centre) for row in unkept.states)
    with pytest.raises(ValueError, match="around must be one of"):
        rank_plans(ReplayedSimulator(data), data, CONFIG, around="mean")


def test_spearman_closed_form():
    assert spearman(np.array([1.0, 2, 3]), np.array([10.0, 20, 30])) == pytest.approx(1.0)
    assert spearman(np.array([1.0, 2, 3]), np.array([3.0, 2, 1])) == pytest.approx(-1.0)
    # Tied scores share their mean rank: ranks (0.5, 0.5, 2) against (0, 1, 2) give 1.5 / sqrt(1.5 * 2).
    assert spearman(np.array([1.0, 1, 2]), np.array([1.0, 2, 3])) == pytest.approx(1.5 / np.sqrt(3.0))
    assert np.isnan(spearman(np.array([1.0, 1, 1]), np.array([1.0, 2, 3])))


def test_the_simulator_as_its_own_model_ranks_perfectly_and_its_negation_backwards():
    data = random_dataset()
    report = rank_plans(ReplayedSimulator(data), data, CONFIG, n_states=4, n_threads=1)
    assert report.summary["n_states"] == 4 and len(report.states) == 4
    for row in report.states:
        assert row.spearman == pytest.approx(1.0)
        assert row.regret == pytest.approx(0.0, abs=1e-12)
        assert row.true_picked == pytest.approx(row.true_best)
        assert row.predicted_picked == pytest.approx(row.true_best)
        assert row.true_best > row.true_mean
        assert row.candidate_mse == pytest.approx(0.0, abs=1e-12) and row.candidate_mse_last == pytest.approx(
            0.0, abs=1e-12
        )
    backwards = rank_plans(ReplayedSimulator(data, sign=-1.0), data, CONFIG, n_states=4, n_threads=1)
    for row in backwards.states:
        assert row.spearman == pytest.approx(-1.0)
        assert row.regret > 1.0  # the worst candidate, worse than a random one
        assert row.predicted_picked == pytest.approx(-row.true_picked)
    # The same seed draws the same states and candidates.
    again = rank_plans(ReplayedSimulator(data), data, CONFIG, n_states=4, n_threads=1)
    assert [(r.episode, r.step, r.true_mean) for r in again.states] == [
        (r.episode, r.step, r.true_mean) for r in report.states
    ]


def test_the_planners_reward_options_are_what_both_rank_by():
    # ball_in_cup's rim_path=1 measures the distance to the cup over its rim, never shorter than the straight
    # line: a hanging ball earns less by it, and the simulator ranked by it still ranks perfectly.
    data = random_dataset("ball_in_cup-catch", steps=20)
    config = planner_preset("ball_in_cup-catch", n_particles=16, horizon_s=0.1, point_dt=0.05)
    options = {"rim_path": 1.0}
    plain = rank_plans(ReplayedSimulator(data), data, config, n_states=3, n_threads=1)
    aimed = rank_plans(
        ReplayedSimulator(data, reward_options=options),
        data,
        config.replace(reward_options=options),
        n_states=3,
        n_threads=1,
    )
    for a, b in zip(aimed.states, plain.states, strict=True):
        assert (a.episode, a.step) == (b.episode, b.step)
        assert a.true_mean <= b.true_mean and a.predicted_picked == pytest.approx(a.true_best)
    assert sum(a.true_mean for a in aimed.states) < sum(b.true_mean for b in plain.states)
    with pytest.raises(ValueError, match="reward_options"):
        rank_plans(ReplayedSimulator(data), data, config.replace(reward_options=options), n_states=1, n_threads=1)


def tiny_learned_model():
    from mbrl_gym.envs import get_task_spec
    from mbrl_gym.models import DynamicsEnsemble, ModelConfig
    from mbrl_gym.planning import LearnedDynamics

    torch.manual_seed(0)
    spec = get_task_spec(TASK)
    model = DynamicsEnsemble(ModelConfig(hidden_sizes=(8,), n_members=2, dt=0.01), spec.obs_dim, spec.action_dim)
    return LearnedDynamics(model, spec.reward, spec.action_low, spec.action_high, task=TASK)


def test_a_learned_model_is_ranked_between_the_two():
    dynamics = tiny_learned_model()
    data = random_dataset()
    report = rank_plans(dynamics, data, CONFIG, n_states=3, n_threads=1)
    for row in report.states:
        assert -1.0 <= row.spearman <= 1.0 and np.isfinite(row.regret)
        assert row.candidate_mse > 0 and np.isfinite(row.candidate_mse_last)  # an untrained model errs
    assert set(report.to_dict()) == {"summary", "states"}


def test_bad_inputs_are_clear_errors():
    data = random_dataset(n_episodes=1, steps=5)
    env = make_dmc_env(TASK, control_timestep=0.01)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="is the simulator itself"):
        rank_plans(SimulatorDynamics(env, n_threads=1), data, CONFIG)
    with pytest.raises(ValueError, match="n_states must be a positive"):
        rank_plans(ReplayedSimulator(data), data, CONFIG, n_states=0)
    with pytest.raises(ValueError, match="scores plans by cartpole-swingup's reward"):
        rank_plans(ReplayedSimulator(data), data, CONFIG, task="cartpole-balance")
    stateless = random_dataset(n_episodes=1, steps=5, with_states=False)
    with pytest.raises(ValueError, match="stores no simulator states"):
        rank_plans(ReplayedSimulator(data), stateless, CONFIG)
    other = random_dataset(task="pendulum-swingup", n_episodes=1, steps=5, dt=0.02)
    with pytest.raises(ValueError, match="recorded on pendulum-swingup"):
        rank_plans(ReplayedSimulator(data), other, CONFIG)


def test_planner_episodes_record_the_states_planning_reaches():
    from mbrl_gym.evaluation.ranking import planner_episodes

    # The true-model planner's states, restorable: its own simulator ranks them perfectly.
    data = planner_episodes(None, CONFIG, task=TASK, episodes=2, time_limit_s=0.05, seed=3, n_threads=1)
    assert len(data) == 2 and [ep.seed for ep in data] == [3, 4] and [ep.id for ep in data] == [0, 1]
    assert all(len(ep) == 5 and ep.states.shape[0] == 6 for ep in data)  # 0.05 s at the replan interval 0.01 s
    assert data.info.task == TASK and data.info.control_dt == pytest.approx(0.01)
    report = rank_plans(ReplayedSimulator(data), data, CONFIG, n_states=3, n_threads=1)
    assert all(row.spearman == pytest.approx(1.0) for row in report.states)
    # A learned model's planner: its own states, from the environment's (the model is untrained).
    own = planner_episodes(tiny_learned_model(), CONFIG, episodes=1, time_limit_s=0.03, seed=0)
    assert own.info.task == TASK and len(own[0]) == 3 and own[0].states.shape[0] == 4
    assert rank_plans(tiny_learned_model(), own, CONFIG, n_states=2, n_threads=1).summary["n_states"] == 2
    env = make_dmc_env(TASK, control_timestep=0.01)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="pass None for the true model"):
        planner_episodes(SimulatorDynamics(env, n_threads=1), CONFIG, task=TASK)
    with pytest.raises(ValueError, match="episodes must be a positive"):
        planner_episodes(None, CONFIG, task=TASK, episodes=0)
    with pytest.raises(ValueError, match="give the task"):
        planner_episodes(None, CONFIG)
