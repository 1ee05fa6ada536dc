"""SnapshotCallback and TransitionLogger against SB3's own state: Monitor returns, replay buffer, the simulator."""

import json

import gymnasium as gym
import numpy as np
import pytest
import torch
from stable_baselines3 import PPO, SAC
from stable_baselines3.common.callbacks import CallbackList
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv

from mbrl_gym.data import RecordSimState, SnapshotCallback, TransitionLogger, snapshot_schedule

EPISODE = 10  # steps: 0.5 s at 0.05 s
SMALL_SAC = dict(learning_starts=30, batch_size=16, policy_kwargs=dict(net_arch=[16, 16]), verbose=0)


def make_env(record_state=False):
    env = gym.make("mbrl_gym/cartpole-swingup-v0", control_timestep=0.05, time_limit_s=0.5)
    return Monitor(RecordSimState(env) if record_state else env)


def actor_params(model):
    return {k: v.clone() for k, v in model.policy.actor.state_dict().items()}


def assert_same_params(a, b):
    assert a.keys() == b.keys()
    for key in a:
        assert torch.equal(a[key], b[key]), key


def restep(episode_obs, actions, states, rewards=None):
    """Step a fresh env from each stored state with the stored action; return max deviations."""
    env = gym.make("mbrl_gym/cartpole-swingup-v0", control_timestep=0.05, time_limit_s=0.5)
    env.reset(seed=0)
    base = env.unwrapped
    obs_err, reward_err = 0.0, 0.0
    for t in range(len(actions)):
        base.set_state(states[t])
        obs, reward, *_ = env.step(actions[t])
        obs_err = max(obs_err, float(np.abs(obs - episode_obs[t + 1]).max()))
        if rewards is not None:
            reward_err = max(reward_err, abs(reward - rewards[t]))
    env.close()
    return obs_err, reward_err


def test_snapshots_at_chosen_timesteps_are_the_model_trained_that_far(tmp_path):
    env = make_env()
    model = SAC("MlpPolicy", env, seed=0, **SMALL_SAC)
    callback = SnapshotCallback(tmp_path / "snaps", timesteps=[50, 120])
    model.learn(200, callback=callback)

    assert [s.timestep for s in callback.snapshots] == [50, 120]
    index = json.loads((tmp_path / "snaps" / "snapshots.json").read_text())
    assert [s["timestep"] for s in index] == [50, 120] and index[0]["path"] == "snapshot_0.zip"
    # The recorded training return is Monitor's (which rounds to 6 decimals): the 5 (then 12) episodes
    # finished by then.
    returns = env.get_episode_rewards()
    assert callback.snapshots[0].n_episodes == 5
    assert callback.snapshots[0].mean_return == pytest.approx(np.mean(returns[:5]), abs=1e-6)
    assert callback.snapshots[1].mean_return == pytest.approx(np.mean(returns[2:12]), abs=1e-6)  # the last 10
    assert callback.snapshots[0].mean_score == pytest.approx(np.mean(returns[:5]) * 1000 / EPISODE, abs=1e-3)

    # A snapshot at timestep 50 is exactly the model that learn(50) trains from the same seed.
    snapshot = SAC.load(tmp_path / "snaps" / "snapshot_0.zip")
    assert snapshot.num_timesteps == 50
    reference = SAC("MlpPolicy", make_env(), seed=0, **SMALL_SAC).learn(50)
    assert_same_params(actor_params(snapshot), actor_params(reference))
    later = SAC.load(tmp_path / "snaps" / "snapshot_1.zip")
    assert not torch.equal(later.policy.actor.mu.weight, snapshot.policy.actor.mu.weight)


def test_evenly_spaced_snapshots_end_with_the_trained_model(tmp_path):
    model = SAC("MlpPolicy", make_env(), seed=1, **SMALL_SAC)
    callback = SnapshotCallback(tmp_path, n_snapshots=3)
    model.learn(120, callback=callback)
    assert [s.timestep for s in callback.snapshots] == snapshot_schedule(120, 3) == [2, 61, 120]
    assert callback.snapshots[0].n_episodes == 0 and np.isnan(callback.snapshots[0].mean_return)
    assert_same_params(actor_params(SAC.load(tmp_path / "snapshot_2.zip")), actor_params(model))


def test_snapshot_callback_rejects_bad_requests(tmp_path):
    with pytest.raises(ValueError, match="exactly one of"):
        SnapshotCallback(tmp_path)
    model = SAC("MlpPolicy", make_env(), seed=0, **SMALL_SAC)
    with pytest.raises(ValueError, match="after the end of training"):
        model.learn(20, callback=SnapshotCallback(tmp_path, timesteps=[10, 40]))
    with pytest.raises(ValueError, match="5 snapshots do not fit in 3 training timesteps"):
        model.learn(3, callback=SnapshotCallback(tmp_path, n_snapshots=5))


def test_transition_log_equals_the_replay_buffer_and_the_simulator(tmp_path):
    model = SAC("MlpPolicy", make_env(record_state=True), seed=0, **SMALL_SAC)
    logger = TransitionLogger(chunk_steps=7)  # several chunks and a partial one
    model.learn(45, callback=logger)  # 4 whole episodes and a running one
    data = logger.transitions()
    n = len(logger)
    assert n == 45 and data["observations"].shape == (45, 5) and data["states"].shape == (45, 7)
    rb = model.replay_buffer
    np.testing.assert_array_equal(data["observations"], rb.observations[:n, 0])
    np.testing.assert_array_equal(data["next_observations"], rb.next_observations[:n, 0])
    np.testing.assert_array_equal(data["actions"], rb.actions[:n, 0])  # cartpole's bounds are [-1, 1]
    np.testing.assert_allclose(data["rewards"], rb.rewards[:n, 0], rtol=1e-6)
    np.testing.assert_array_equal(data["terminations"] | data["truncations"], rb.dones[:n, 0].astype(bool))
    np.testing.assert_array_equal(data["truncations"], rb.timeouts[:n, 0].astype(bool))
    assert data["truncations"].sum() == 4 and not data["terminations"].any()
    np.testing.assert_allclose(data["rewards"], data["dense_reward"])

    episodes = logger.episodes()
    assert [len(e) for e in episodes] == [EPISODE] * 4
    assert len(logger.episodes(include_unfinished=True)) == 5
    for episode in episodes:
        # The terminal observation is the true last one: re-stepping the simulator from each stored
        # state with the stored action reproduces every next observation and reward.
        obs_err, reward_err = restep(episode.observations, episode.actions, episode.states, episode.rewards)
        assert obs_err < 1e-6 and reward_err < 1e-9
    logger.save_npz(tmp_path / "log.npz")
    with np.load(tmp_path / "log.npz") as saved:
        np.testing.assert_array_equal(saved["next_observations"], data["next_observations"])


def test_on_policy_vectorised_training_logs_whole_episodes_and_snapshots(tmp_path):
    venv = DummyVecEnv([lambda: make_env(record_state=True) for _ in range(2)])
    model = PPO("MlpPolicy", venv, n_steps=16, batch_size=32, n_epochs=1, seed=0, policy_kwargs=dict(net_arch=[16]))
    logger, snapshots = TransitionLogger(), SnapshotCallback(tmp_path, n_snapshots=2)
    model.learn(128, callback=CallbackList([logger, snapshots]))

    assert [s.timestep for s in snapshots.snapshots] == [32, 128]  # PPO snapshots fall between rollouts
    assert PPO.load(tmp_path / "snapshot_0.zip").num_timesteps == 32
    data = logger.transitions()
    assert len(logger) == model.num_timesteps == 128
    assert set(np.unique(data["env"])) == {0, 1}
    assert np.all(np.abs(data["actions"]) <= 1.0)  # what the env received (PPO's clipped actions)
    # Within an episode each next observation is the following step's observation.
    for episode_id in np.unique(data["episode"]):
        rows = np.flatnonzero(data["episode"] == episode_id)
        assert len(set(data["env"][rows])) == 1
        np.testing.assert_array_equal(data["next_observations"][rows[:-1]], data["observations"][rows[1:]])
    episodes = logger.episodes()
    assert len(episodes) == 12 and all(len(e) == EPISODE and e.truncations[-1] for e in episodes)
    for episode in episodes[:4]:
        obs_err, _ = restep(episode.observations, episode.actions, episode.states)
        assert obs_err < 1e-6
