"""MPCPolicy in a plain Gymnasium loop, SB3's evaluate_policy, DummyVecEnv and EvalCallback."""

import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch
from stable_baselines3.common.callbacks import EvalCallback
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.vec_env import DummyVecEnv

from mbrl_gym.planning import MPCPolicy, planner_preset, true_model_policy

from .toy import PointDynamics

# A cheap planner: short horizon, few particles; cartpole with 0.05 s control steps.
SMALL = planner_preset(
    "cartpole-swingup", n_particles=40, horizon_s=0.8, point_dt=0.1, replan_interval_s=None, dynamics_dt=None
)


def make_env(seconds=2.0):
    return gym.make("mbrl_gym/cartpole-swingup-v0", control_timestep=0.05, time_limit_s=seconds)


def run(policy, env, seed):
    obs, _ = env.reset(seed=seed)
    policy.reset()
    total, done = 0.0, False
    while not done:
        action, _ = policy.predict(obs)
        assert env.action_space.contains(action)
        obs, r, terminated, truncated, info = env.step(action)
        total += r
        done = terminated or truncated
    return info["score"]


def test_true_model_mpc_in_a_plain_gym_loop_beats_doing_nothing():
    env = make_env(3.0)
    policy = true_model_policy(env, SMALL, seed=0)
    score = run(policy, env, seed=0)
    env.reset(seed=0)
    passive = 0.0
    for _ in range(env.unwrapped.max_episode_steps):
        *_, info = env.step(np.zeros(1, np.float32))
    passive = info["score"]
    assert score > passive + 150  # swinging the pole up earns what hanging never does
    history = policy.diagnostics()
    assert len(history) == 60 and all(d.replanned for d in history)
    # With the exact simulator the predicted reward of each executed step is the observed one.
    discrepancies = [d.reward_discrepancy for d in history if d.reward_discrepancy is not None]
    assert len(discrepancies) == 59 and max(abs(x) for x in discrepancies) < 1e-4


def test_seeded_policies_act_identically():
    actions = []
    for _ in range(2):
        env = make_env(0.5)
        policy = true_model_policy(env, SMALL, seed=11)
        obs, _ = env.reset(seed=2)
        seq = []
        for _ in range(5):
            a, _ = policy.predict(obs)
            obs, *_ = env.step(a)
            seq.append(a)
        actions.append(np.array(seq))
    np.testing.assert_array_equal(actions[0], actions[1])


def test_set_random_seed_restarts_the_sampling_as_a_new_policy_would():
    def actions_from(policy, env, reset_seed=2):
        obs, _ = env.reset(seed=reset_seed)
        policy.reset()
        seq = []
        for _ in range(4):
            a, _ = policy.predict(obs)
            obs, *_ = env.step(a)
            seq.append(a)
        return np.array(seq)

    env = make_env(0.5)
    used = true_model_policy(env, SMALL, seed=5)
    first = actions_from(used, env)
    assert not np.array_equal(actions_from(used, env), first)  # the sampling went on
    used.set_random_seed(11)
    fresh_env = make_env(0.5)
    np.testing.assert_array_equal(
        actions_from(used, env), actions_from(true_model_policy(fresh_env, SMALL, seed=11), fresh_env)
    )


def test_evaluate_policy_on_a_plain_env_and_on_a_dummy_vec_env():
    env = make_env(0.5)
    policy = true_model_policy(env, SMALL, seed=0)
    mean, std = evaluate_policy(policy, env, n_eval_episodes=2, warn=False)
    assert np.isfinite(mean) and mean > 0
    venv = DummyVecEnv([lambda: make_env(0.5) for _ in range(2)])
    policy = true_model_policy(venv, SMALL, seed=0)
    assert len(policy.dynamics) == 2 and policy.dynamics[0].env is venv.envs[0].unwrapped
    rewards, lengths = evaluate_policy(policy, venv, n_eval_episodes=4, warn=False, return_episode_rewards=True)
    assert len(rewards) == 4 and all(n == 10 for n in lengths)


def test_policy_bound_to_other_envs_is_a_clear_error():
    venv = DummyVecEnv([lambda: make_env(0.5) for _ in range(2)])
    policy = true_model_policy(venv, SMALL, seed=0)
    obs = venv.reset()
    with pytest.raises(ValueError, match="bound to 2 environments"):
        policy.predict(obs[:1])
    other = make_env(0.5)
    single = true_model_policy(other, SMALL)
    with pytest.raises(ValueError, match="does not match the bound environment"):
        single.predict(obs[0] + 1.0)


def test_eval_callback_accepts_the_policy_as_its_model(tmp_path):
    eval_env = DummyVecEnv([lambda: make_env(0.5)])
    policy = true_model_policy(eval_env, SMALL, seed=0)  # bound to the env the callback evaluates
    assert policy.get_env() is eval_env
    callback = EvalCallback(eval_env, n_eval_episodes=2, eval_freq=1, warn=False, log_path=str(tmp_path))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        callback.init_callback(policy)
    assert callback.on_step()
    assert np.isfinite(callback.last_mean_reward) and callback.last_mean_reward > 0
    logged = np.load(tmp_path / "evaluations.npz")
    assert logged["results"].shape == (1, 2)


def test_replan_interval_and_episode_start_reset():
    dynamics = PointDynamics(dt=0.05)
    cfg = planner_preset("cartpole-swingup", horizon_s=0.5, point_dt=0.1, n_particles=20, replan_interval_s=0.15)
    policy = MPCPolicy(dynamics, cfg, control_dt=0.05, seed=0)
    obs = np.zeros(1, np.float32)
    for _ in range(7):
        policy.predict(obs)
    assert [d.replanned for d in policy.diagnostics()] == [True, False, False, True, False, False, True]
    assert dynamics.calls == 3
    # A shared model serves a batch of environments; episode_start resets only those envs' plans.
    batch = np.zeros((3, 1), np.float32)
    actions, state = policy.predict(batch, state="kept", episode_start=np.array([True, False, False]))
    assert actions.shape == (3, 1) and state == "kept"
    assert len(policy.diagnostics(0)) == 1 and len(policy.diagnostics(1)) == 1


def test_bad_observations_raise():
    policy = MPCPolicy(PointDynamics(), SMALL, control_dt=0.05)
    with pytest.raises(ValueError, match="shape"):
        policy.predict(np.zeros(3, np.float32))
    with pytest.raises(ValueError, match="NaN"):
        policy.predict(np.array([np.nan], np.float32))


def test_all_rollouts_diverging_warns_and_still_acts_in_bounds():
    class Diverging(PointDynamics):
        def rollout(self, start, actions):
            out = super().rollout(start, actions)
            out.valid[:] = False
            return out

    policy = MPCPolicy(Diverging(), SMALL, control_dt=0.05)
    with pytest.warns(RuntimeWarning, match="diverged"):
        action, _ = policy.predict(np.zeros(1, np.float32))
    assert np.all(np.isfinite(action)) and np.all(np.abs(action) <= 1)


def test_tensorboard_diagnostics_are_written(tmp_path):
    policy = MPCPolicy(PointDynamics(), SMALL, control_dt=0.05, tensorboard_log=str(tmp_path))
    for _ in range(3):
        policy.predict(np.zeros(1, np.float32))
    policy.close()
    assert any(p.name.startswith("events.out.tfevents") for p in tmp_path.iterdir())
    assert torch.is_tensor(policy.planners[0].initial_points())


def test_a_policy_bound_to_one_simulator_refuses_a_batch_of_observations():
    env = make_env(0.5)
    obs, _ = env.reset(seed=0)
    policy = true_model_policy(env, SMALL, seed=0)
    with pytest.raises(ValueError, match=r"got 3 observations for a policy bound to 1 environment \(one simulator"):
        policy.predict(np.stack([obs] * 3))
    assert len(policy.planners) == 1  # nothing was attached to the one simulator
    action, _ = policy.predict(obs[None])  # a batch of one is that environment's observation
    assert action.shape == (1, 1)


def test_diagnostics_stay_bounded_in_a_loop_that_never_starts_an_episode(monkeypatch):
    from mbrl_gym.planning import mpc_policy

    monkeypatch.setattr(mpc_policy, "HISTORY_LIMIT", 25)
    cfg = planner_preset("cartpole-swingup", horizon_s=0.2, point_dt=0.1, n_particles=4, replan_interval_s=None)
    policy = MPCPolicy(PointDynamics(dt=0.05), cfg, control_dt=0.05, seed=0)
    obs = np.zeros(1, np.float32)
    for step in range(100):
        policy.predict(obs)
        assert len(policy.diagnostics()) == min(step + 1, 25)
    # The kept steps are the latest: every one still got its observed reward but the newest.
    history = policy.diagnostics()
    assert [d.observed_reward is None for d in history] == [False] * 24 + [True]


def test_bind_env_checks_the_envs_and_env_is_read_only():
    venv = DummyVecEnv([lambda: make_env(0.5) for _ in range(2)])
    policy = true_model_policy(venv, SMALL, seed=0)
    assert policy.env is venv and policy.get_env() is venv
    with pytest.raises(ValueError, match=r"got 1 environment\(s\) for a policy planning with 2 simulator\(s\)"):
        policy.bind_env(make_env(0.5))
    with pytest.raises(AttributeError):
        policy.env = venv  # bound through bind_env or the constructor only
    # A learned (shared) model serves any number of envs; a plain env is wrapped as SB3 does.
    shared = MPCPolicy(PointDynamics(), SMALL, control_dt=0.05)
    assert shared.env is None
    with pytest.raises(ValueError, match="observations have 5 values, the policy's dynamics 1"):
        shared.bind_env(make_env(0.5))
    single = true_model_policy(make_env(0.5), SMALL)
    assert isinstance(single.env, DummyVecEnv) and single.env.num_envs == 1
