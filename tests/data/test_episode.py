"""EpisodeRecorder: the steps a loop hands it, as an Episode in Minari's convention."""

import gymnasium as gym
import numpy as np
import pytest

from mbrl_gym.data import Episode, EpisodeRecorder


def test_a_recorded_dm_control_episode_replays_in_the_simulator():
    env = gym.make("mbrl_gym/cartpole-swingup-v0", time_limit_s=0.2)
    obs, _ = env.reset(seed=3)
    recorder = EpisodeRecorder(obs, state=env.unwrapped.get_state())
    rng = np.random.default_rng(0)
    done = False
    while not done:
        action = rng.uniform(-1, 1, size=env.action_space.shape).astype(np.float32)
        obs, reward, terminated, truncated, info = env.step(action)
        recorder.step(action, reward, obs, terminated, truncated, info, env.unwrapped.get_state())
        done = terminated or truncated
    episode = recorder.episode(seed=3, metadata={"score": 1.0})
    assert isinstance(episode, Episode) and len(episode) == len(recorder) == 20
    assert episode.seed == 3 and episode.metadata == {"score": 1.0}
    assert episode.truncations.tolist() == [False] * 19 + [True] and not episode.terminations.any()
    assert set(episode.infos) == {"task_reward", "dense_reward", "state"}
    assert episode.states.shape[0] == 21 and episode.observations.dtype == np.float32
    # a second environment from the same seed, stepped with the recorded actions, sees what was recorded
    replay = gym.make("mbrl_gym/cartpole-swingup-v0", time_limit_s=0.2)
    first, _ = replay.reset(seed=3)
    np.testing.assert_array_equal(episode.observations[0], first)
    for t, action in enumerate(episode.actions):
        obs, reward, *_, info = replay.step(action)
        np.testing.assert_array_equal(episode.observations[t + 1], obs)
        assert episode.rewards[t] == reward and episode.infos["task_reward"][t] == info["task_reward"]
        np.testing.assert_array_equal(episode.states[t + 1], replay.unwrapped.get_state())


def test_info_keys_keep_the_named_entries_and_mark_a_missing_one():
    recorder = EpisodeRecorder(np.zeros(2), info_keys=("task_reward",))
    recorder.step(np.ones(1), 0.5, np.ones(2), False, False, {"task_reward": 0.25, "dense_reward": 0.5})
    recorder.step(np.ones(1), 0.5, np.ones(2), True, False, {})
    episode = recorder.episode()
    assert set(episode.infos) == {"task_reward"}
    np.testing.assert_array_equal(episode.infos["task_reward"], [0.25, np.nan])
    assert episode.terminations.tolist() == [False, True] and episode.actions.dtype == np.float32


def test_by_default_only_rewards_every_step_reported_are_kept():
    recorder = EpisodeRecorder(np.zeros(2))
    recorder.step(np.ones(1), 1.0, np.ones(2), False, False, {"task_reward": 1.0, "late_reward": 2.0, "score": 3})
    recorder.step(np.ones(1), 1.0, np.ones(2), False, True, {"task_reward": 0.0, "note_reward": "text"})
    assert set(recorder.episode().infos) == {"task_reward"}  # late_reward missed a step; the rest are no floats


def test_a_recorder_says_what_it_is_missing():
    with pytest.raises(ValueError, match="at least one step"):
        EpisodeRecorder(np.zeros(2)).episode()
    keeps_states = EpisodeRecorder(np.zeros(2), state=np.zeros(3))
    with pytest.raises(ValueError, match="pass the state after every step"):
        keeps_states.step(np.ones(1), 0.0, np.ones(2), False, False)
