import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env
from stable_baselines3 import PPO
from stable_baselines3.common.evaluation import evaluate_policy

from mbrl_gym.models import ModelConfig, TrainingConfig, save_model
from mbrl_gym.wrappers import LearnedModelEnv, ModelLearningWrapper

MODEL = ModelConfig(hidden_sizes=(32, 32), n_members=3, dt=0.05)
TRAINING = TrainingConfig(n_updates=60, eval_every=30, batch_size=32, learning_rate=3e-3, multi_step_horizon=2)


def real_env(seconds=1.0):
    return gym.make("mbrl_gym/cartpole-swingup-v0", control_timestep=0.05, time_limit_s=seconds)


def test_model_learning_wrapper_records_an_sb3_agents_transitions_and_trains():
    env = ModelLearningWrapper(real_env(), MODEL, TRAINING, train_every=100, min_steps=50)
    agent = PPO("MlpPolicy", env, n_steps=64, batch_size=32, n_epochs=1, seed=0, policy_kwargs={"net_arch": [16]})
    agent.learn(total_timesteps=128)
    assert env.total_steps >= 128 and env.n_transitions == env.total_steps
    assert env.model is not None and env.last_fit.history  # trained on schedule at step 100
    data = env.recorded()
    # Episodes are whole: 20 steps of 0.05 s, the last observation the true terminal one.
    finished = [a for a in data.actions if len(a) == 20]
    assert len(finished) >= 5
    assert data.observations[0].shape == (21, 5)
    fit = env.train_model()  # on demand, on everything so far
    assert fit.model is env.model


def test_recorded_transitions_equal_the_environment_steps():
    env = ModelLearningWrapper(real_env(0.5), MODEL, TRAINING)
    obs, _ = env.reset(seed=1)
    seen = [obs]
    actions = np.linspace(-1, 1, 10, dtype=np.float32)[:, None]
    for a in actions:
        obs, *_ = env.step(a)
        seen.append(obs)
    data = env.recorded()
    np.testing.assert_array_equal(data.observations[0], np.array(seen))
    np.testing.assert_array_equal(data.actions[0], actions)
    with pytest.raises(ValueError, match="no transitions"):
        ModelLearningWrapper(real_env(), MODEL, TRAINING).recorded()


@pytest.fixture(scope="module")
def trained_model():
    env = ModelLearningWrapper(real_env(2.0), MODEL, TRAINING)
    rng = np.random.default_rng(0)
    for ep in range(6):
        env.reset(seed=ep)
        done = False
        while not done:
            *_, terminated, truncated, _ = env.step(rng.uniform(-1, 1, 1).astype(np.float32))
            done = terminated or truncated
    return env.train_model().model, env.recorded()


def test_learned_model_env_passes_the_checker_and_uses_the_task_reward(trained_model):
    model, data = trained_model
    starts = np.concatenate(data.observations)
    env = LearnedModelEnv(model, "cartpole-swingup", start_observations=starts)
    check_env(env, skip_render_check=True)
    obs, info = env.reset(seed=3)
    action = np.array([0.5], np.float32)
    nxt, reward, terminated, truncated, info = env.step(action)
    member = info["member"]
    expected = model.step(torch.from_numpy(obs)[None, None].expand(3, 1, 5), torch.tensor([[[0.5]]]).expand(3, 1, 1))
    np.testing.assert_allclose(nxt, expected[member, 0].detach().numpy(), rtol=1e-5, atol=1e-6)
    assert reward == pytest.approx(float(env.reward_fn(nxt.astype(np.float64), action.astype(np.float64))))
    assert env.max_episode_steps == 200  # 10 s of cartpole at the model's 0.05 s


def test_learned_model_env_member_modes_and_real_env_starts(trained_model, tmp_path):
    model, _ = trained_model
    per_step = LearnedModelEnv(model, "cartpole-swingup", real_env=real_env(), member="step", max_episode_steps=30)
    per_step.reset(seed=0)
    members = {per_step.step(np.zeros(1, np.float32))[4]["member"] for _ in range(30)}
    assert len(members) > 1
    save_model(model, tmp_path / "model.pt", {"task": "cartpole-swingup"})
    loaded = LearnedModelEnv.from_checkpoint(str(tmp_path / "model.pt"), real_env=real_env())
    assert loaded.spec_task.name == "cartpole-swingup"
    with pytest.raises(ValueError, match="exactly one"):
        LearnedModelEnv(model, "cartpole-swingup")
    with pytest.raises(ValueError, match="do not match"):
        LearnedModelEnv(model, "walker-walk", real_env=real_env())


def test_an_sb3_agent_trains_in_imagination_and_runs_on_the_real_env(trained_model):
    model, data = trained_model
    imagined = LearnedModelEnv(
        model, "cartpole-swingup", start_observations=np.concatenate(data.observations), max_episode_steps=40
    )
    agent = PPO("MlpPolicy", imagined, n_steps=64, batch_size=32, n_epochs=1, seed=0, policy_kwargs={"net_arch": [16]})
    agent.learn(total_timesteps=128)
    mean, _ = evaluate_policy(agent, real_env(), n_eval_episodes=1, warn=False)
    assert np.isfinite(mean)
