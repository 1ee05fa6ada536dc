"""Action repeat: the agent decides every k control steps; the dataset records every control step."""

import json
import pickle
import shutil

import gymnasium as gym
import numpy as np
import pytest

from mbrl_gym.data import collect, load_episodes, plan_collection
from mbrl_gym.data.collection_plan import decisions_at
from mbrl_gym.data.rollout import record_episode
from mbrl_gym.data.wrappers import ActionRepeat

from .conftest import REPEAT, tiny_config


def make_env():
    return gym.make("mbrl_gym/cartpole-swingup-v0", control_timestep=0.05, time_limit_s=0.5)


class Ramp:
    """Acts with a new action at every call and counts the observations it was asked about."""

    def __init__(self):
        self.seen = []

    def predict(self, observation, state=None, episode_start=None, deterministic=False):
        self.seen.append(np.array(observation, copy=True))
        return np.array([0.9 - 0.3 * len(self.seen)], dtype=np.float32), None


def test_the_wrapper_sums_the_rewards_of_the_held_action_and_stops_at_the_time_limit():
    wrapped, reference = ActionRepeat(make_env(), REPEAT, record_steps=True), make_env()
    obs, _ = wrapped.reset(seed=5)
    np.testing.assert_array_equal(obs, reference.reset(seed=5)[0])
    lengths = []
    for action in (0.5, -0.7, 0.2, 1.0):
        obs, reward, terminated, truncated, info = wrapped.step(np.array([action], dtype=np.float32))
        rewards = []
        for _ in range(REPEAT):
            ref_obs, ref_reward, _, ref_truncated, _ = reference.step(np.array([action], dtype=np.float32))
            rewards.append(ref_reward)
            if ref_truncated:
                break
        np.testing.assert_array_equal(obs, ref_obs)
        assert reward == pytest.approx(sum(rewards), rel=1e-12) and truncated == ref_truncated
        assert info["inner_steps"]["rewards"] == rewards
        lengths.append(len(rewards))
    assert lengths == [3, 3, 3, 1] and truncated and not terminated


def test_rollouts_hold_each_decision_and_record_every_step_as_the_env_gives_it():
    policy, env = Ramp(), make_env()
    episode = record_episode(policy, env, seed=7, action_repeat=REPEAT)
    assert len(episode) == 10 and len(policy.seen) == 4  # decisions at steps 0, 3, 6, 9
    for start, seen in zip(range(0, 10, REPEAT), policy.seen, strict=True):
        np.testing.assert_array_equal(seen, episode.observations[start])
        assert (episode.actions[start : start + REPEAT] == episode.actions[start]).all()
    reference = make_env()
    np.testing.assert_array_equal(reference.reset(seed=7)[0], episode.observations[0])
    for t, action in enumerate(episode.actions):
        obs, reward, _, truncated, _ = reference.step(action)
        np.testing.assert_array_equal(obs, episode.observations[t + 1])
        assert reward == episode.rewards[t] and truncated == episode.truncations[t]
    assert episode.metadata["score"] == pytest.approx(episode.rewards.sum() * 100)


def test_an_episode_takes_ceil_t_over_k_decisions():
    assert [decisions_at(t, 10, 3) for t in (0, 10, 30, 5, 6, 7)] == [0, 4, 12, 2, 2, 3]
    assert [decisions_at(t, 10, 1) for t in (0, 10, 30)] == [0, 10, 30]


def test_snapshots_are_placed_in_control_steps_and_the_agent_counts_decisions(repeated_collection):
    config, result = repeated_collection
    plan = plan_collection(config)
    assert plan.snapshot_steps == plan_collection(tiny_config()).snapshot_steps == (10, 110, 200)
    assert plan.snapshot_decisions == (4, 44, 80) and plan.total_decisions == 80
    assert [s["timestep"] for s in result.snapshots] == list(plan.snapshot_steps)
    meta = load_episodes(result.out_dir).info.metadata
    assert meta["action_repeat"] == REPEAT and meta["agent_dt"] == pytest.approx(0.15)
    assert meta["snapshot_decisions"] == [4, 44, 80] and meta["collect_config"]["action_repeat"] == REPEAT
    assert meta["hyperparameters"]["buffer_size"] == 80  # one slot per decision


def test_every_rollout_step_is_recorded_with_actions_held_over_blocks(repeated_collection):
    _, result = repeated_collection
    data = load_episodes(result.out_dir)
    env = make_env()
    for episode in data:
        assert len(episode) == 10
        for start in range(0, 10, REPEAT):
            assert (episode.actions[start : start + REPEAT] == episode.actions[start]).all()
        assert not np.array_equal(episode.actions[0], episode.actions[REPEAT])
        np.testing.assert_array_equal(env.reset(seed=episode.seed)[0], episode.observations[0])
        for t, action in enumerate(episode.actions):
            obs, reward, *_ = env.step(action)
            np.testing.assert_array_equal(obs, episode.observations[t + 1])
            np.testing.assert_array_equal(env.unwrapped.get_state(), episode.states[t + 1])
            assert reward == episode.rewards[t]


def test_the_agent_learns_from_k_step_rewards_and_the_stream_logs_every_control_step(repeated_collection):
    _, result = repeated_collection
    stream = load_episodes(result.out_dir / "minari" / "mbrl_gym" / "cartpole-swingup-sac-training-v0")
    assert stream.num_steps == 200 and len(stream) == 20  # every control step of the 20 training episodes
    progress = json.loads((result.out_dir / "progress.json").read_text())
    with open(result.out_dir / progress["checkpoint"]["replay_buffer"], "rb") as handle:
        buffer = pickle.load(handle)
    assert buffer.size() == 80  # 4 decisions per 10-step episode
    agent_rewards = buffer.rewards[:80, 0].reshape(20, 4)
    env = make_env()
    for index, episode in enumerate(stream):
        blocks = [episode.infos["dense_reward"][s : s + REPEAT].sum() for s in range(0, 10, REPEAT)]
        np.testing.assert_allclose(agent_rewards[index], blocks, rtol=1e-6)
        np.testing.assert_array_equal(buffer.actions[index * 4 : index * 4 + 4, 0], episode.actions[::REPEAT])
        env.reset(seed=0)
        for t in range(len(episode)):
            env.unwrapped.set_state(episode.states[t])
            obs, reward, *_ = env.step(episode.actions[t])
            np.testing.assert_array_equal(obs, episode.observations[t + 1])
            assert reward == episode.infos["dense_reward"][t]


def test_a_folder_from_before_action_repeat_resumes_and_another_repeat_is_refused(tiny_collection, tmp_path):
    config, result = tiny_collection
    out = tmp_path / "old"
    shutil.copytree(result.out_dir, out)
    recorded = json.loads((out / "config.json").read_text())
    del recorded["action_repeat"]
    (out / "config.json").write_text(json.dumps(recorded))
    assert collect(config, out, progress=False, log=None).summary == result.summary
    with pytest.raises(ValueError, match=r"another config \(action_repeat: 1 -> 2\)"):
        collect(config.replace(action_repeat=2), out, progress=False, log=None)


def test_a_repeat_that_does_not_divide_ppo_episodes_and_a_zero_repeat_are_refused():
    with pytest.raises(ValueError, match="action_repeat=3 does not divide the 10-step episodes"):
        plan_collection(tiny_config(algo="ppo", hyperparams={"n_steps": 20}, action_repeat=3))
    plan = plan_collection(tiny_config(algo="ppo", hyperparams={"n_steps": 20}, action_repeat=2, total_timesteps=120))
    assert plan.granularity == 40 and plan.snapshot_decisions[-1] == plan.total_timesteps // 2
    with pytest.raises(ValueError, match="action_repeat must be a positive integer"):
        tiny_config(action_repeat=0)
