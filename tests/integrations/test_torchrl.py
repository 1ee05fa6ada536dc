"""TorchRL interoperability: every env under GymEnv, the MPC policy in a collector, training from a replay buffer.

References are independent of the code under test: a plain Gymnasium loop (same seeds, same actions), an
``MPCPolicy`` driven by ``predict`` directly, and the closed-form linear system of ``tests/models``.
"""

import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
import torch

from mbrl_gym.envs import get_task_spec, registered_env_ids
from mbrl_gym.integrations.torchrl import (
    MPCPolicyModule,
    ReplayBufferSampler,
    gym_env_of,
    make_torchrl_env,
    trajectories_from_tensordict,
    true_model_module,
)
from mbrl_gym.models import DynamicsEnsemble, ModelConfig, TrainingConfig, evaluate_model, train_model
from mbrl_gym.models.data import WindowSource
from mbrl_gym.planning import LearnedDynamics, MPCPolicy, planner_preset, true_model_policy

from ..models.linear_system import A, B, oscillator

torchrl = pytest.importorskip("torchrl")
from torchrl.collectors import Collector  # noqa: E402  (TorchRL >= 0.13's name for SyncDataCollector)
from torchrl.data.replay_buffers import SliceSampler  # noqa: E402
from torchrl.envs import GymEnv, SerialEnv  # noqa: E402
from torchrl.envs.utils import check_env_specs  # noqa: E402

# The tiny planner of the brief: 16 particles, 0.2 s horizon, replanning every 0.01 s control step.
TINY = planner_preset("cartpole-swingup", n_particles=16, horizon_s=0.2)
CARTPOLE = "mbrl_gym/cartpole-swingup-v0"


def cartpole(seconds: float = 0.05) -> gym.Env:
    return gym.make(CARTPOLE, control_timestep=0.01, time_limit_s=seconds)  # 5 steps per episode by default


# -- environments -----------------------------------------------------------------------------------


@pytest.mark.parametrize("id_", registered_env_ids())
def test_every_env_passes_check_env_specs_and_steps_like_gymnasium(id_):
    env = make_torchrl_env(id_)
    assert isinstance(env.base_env, GymEnv)
    env.set_seed(5)  # resets the Gymnasium env with seed 5; rollout() then resets it once more
    low, high = env.action_spec.space.low.clamp(min=-1), env.action_spec.space.high.clamp(max=1)

    def uniform(td):  # lqr's bounds are +-1e10: actions that large turn float noise into chaos
        return td.set("action", low + (high - low) * torch.rand(low.shape))

    steps = env.rollout(3, uniform)
    # Replayed through the Gymnasium API on the same instance: lqr draws its model at construction.
    reference = gym_env_of(env)
    reference.reset(seed=5)
    obs, _ = reference.reset()
    np.testing.assert_array_equal(steps["observation"][0].numpy(), obs)
    for t in range(3):
        obs, reward, *_ = reference.step(steps["action"][t].numpy())
        np.testing.assert_array_equal(steps["next", "observation"][t].numpy(), obs)
        assert steps["next", "reward"][t, 0].item() == pytest.approx(reward, rel=1e-6, abs=1e-7)
    assert steps["is_init"][:, 0].tolist() == [True, False, False]
    check_env_specs(env)
    env.close()


def test_episode_ends_infos_and_scores_match_gymnasium():
    env = make_torchrl_env(CARTPOLE, control_timestep=0.01, time_limit_s=0.05, info_keys=("task_reward", "score"))
    env.set_seed(1)
    steps = env.rollout(12, break_when_any_done=False)
    check_env_specs(env)
    assert steps["next", "truncated"][:, 0].nonzero().flatten().tolist() == [4, 9]
    assert steps["next", "done"][:, 0].nonzero().flatten().tolist() == [4, 9]
    assert steps["is_init"][:, 0].nonzero().flatten().tolist() == [0, 5, 10]
    reference = cartpole()
    reference.reset(seed=1)
    reference.reset()
    for t in range(10):  # two whole episodes, reset by TorchRL after each done
        *_, truncated, info = reference.step(steps["action"][t].numpy())
        assert steps["next", "task_reward"][t].item() == pytest.approx(info["task_reward"], rel=1e-6)
        assert steps["next", "score"][t].item() == pytest.approx(info.get("score", 0.0), rel=1e-6)
        if truncated:
            reference.reset()


def test_bad_environment_arguments_are_clear_errors():
    with pytest.raises(ValueError, match="unknown task 'cartpole-swingupp'.*did you mean cartpole-swingup"):
        make_torchrl_env("cartpole-swingupp")
    with pytest.raises(ValueError, match=r"unknown info keys \['reward'\]"):
        make_torchrl_env(CARTPOLE, info_keys=("reward",))
    with pytest.raises(ValueError, match="acrobot-swingup has no dense reward"):
        make_torchrl_env("acrobot-swingup", info_keys=("dense_reward",))
    with pytest.raises(ValueError, match="only apply to a task name"):
        make_torchrl_env(cartpole(), time_limit_s=1.0)
    with pytest.raises(TypeError, match="mbrl_gym task"):
        make_torchrl_env(gym.make("CartPole-v1"))
    with pytest.raises(TypeError, match="task name or a Gymnasium env"):
        make_torchrl_env(3)


def test_importing_mbrl_gym_does_not_import_torchrl():
    code = "import sys, mbrl_gym, mbrl_gym.integrations; assert 'torchrl' not in sys.modules, 'torchrl imported'"
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)


# -- the MPC policy in a collector ------------------------------------------------------------------


def test_true_model_policy_in_a_collector_acts_as_in_a_plain_gym_loop():
    env = make_torchrl_env(cartpole())
    module = true_model_module(env, TINY, seed=0)
    env.set_seed(0)
    collector = Collector(env, module, frames_per_batch=8, total_frames=16)
    data = torch.cat([batch.clone() for batch in collector])
    collector.shutdown()

    # The reference: another env and planner, stepped by hand with SB3's predict().
    ref_env = cartpole()
    policy = true_model_policy(ref_env, TINY, seed=0)
    ref_env.reset(seed=0)
    obs, _ = ref_env.reset()
    start, starts = True, []
    for t in range(16):
        np.testing.assert_array_equal(data["observation"][t].numpy(), obs)
        action, _ = policy.predict(obs, episode_start=np.array([start]))
        np.testing.assert_array_equal(data["action"][t].numpy(), action)
        starts.append(start)
        obs, _, terminated, truncated, _ = ref_env.step(action)
        start = terminated or truncated
        if start:
            obs, _ = ref_env.reset()
    assert data["is_init"][:, 0].tolist() == starts
    assert data["is_init"][:, 0].nonzero().flatten().tolist() == [0, 5, 10, 15]
    # The collector's planner started a new plan (and diagnostics) at the last episode start.
    assert len(module.policy.diagnostics()) == 1


def test_true_model_mpc_beats_random_actions_on_cartpole_swingup():
    steps = 50  # one 0.5 s episode
    returns = {}
    for name in ("mpc", "random"):
        env = make_torchrl_env(cartpole(0.5))
        env.set_seed(3)
        policy = true_model_module(env, TINY, seed=0) if name == "mpc" else None
        torch.manual_seed(0)
        collector = Collector(env, policy, frames_per_batch=steps, total_frames=steps)
        batch = next(iter(collector))
        assert batch["next", "done"][:, 0].nonzero().flatten().tolist() == [steps - 1]
        returns[name] = batch["next", "reward"].sum().item()
        collector.shutdown()
    assert returns["mpc"] > 10 * returns["random"] + 1.0, returns


def tiny_learned_policy(seed: int = 0) -> MPCPolicy:
    torch.manual_seed(7)  # the same untrained weights for the collector's policy and the reference's
    model = DynamicsEnsemble(ModelConfig(hidden_sizes=(16,), n_members=2, dt=0.01), 5, 1)
    obs = torch.randn(200, 5)
    model.fit_statistics(obs, torch.rand(200, 1) * 2 - 1, obs + 0.01 * torch.randn(200, 5))
    spec = get_task_spec("cartpole-swingup")
    dynamics = LearnedDynamics(model, spec.reward, spec.action_low, spec.action_high)
    return MPCPolicy(dynamics, TINY, control_dt=0.01, seed=seed)


@pytest.mark.parametrize("n_envs", [1, 2])
def test_learned_model_policy_in_a_collector_acts_as_its_predict(n_envs):
    def make():
        return make_torchrl_env(CARTPOLE, control_timestep=0.01, time_limit_s=0.05)

    env = make() if n_envs == 1 else SerialEnv(n_envs, make)
    env.set_seed(0)
    collector = Collector(env, MPCPolicyModule(tiny_learned_policy()), frames_per_batch=12 * n_envs, total_frames=-1)
    data = next(iter(collector)).reshape(n_envs, 12)  # [env, time]
    collector.shutdown()
    assert data["is_init"][0, :, 0].nonzero().flatten().tolist() == [0, 5, 10]

    reference = tiny_learned_policy()
    for t in range(12):
        starts = data["is_init"][:, t, 0].numpy()
        actions, _ = reference.predict(data["observation"][:, t].numpy(), episode_start=starts)
        np.testing.assert_array_equal(data["action"][:, t].numpy(), actions)
    # Without the episode starts the warm-started plans differ after the first episode.
    ignoring = tiny_learned_policy()
    differs = False
    for t in range(12):
        actions, _ = ignoring.predict(data["observation"][:, t].numpy(), episode_start=np.full(n_envs, t == 0))
        differs |= not np.array_equal(data["action"][:, t].numpy(), actions)
    assert differs


def test_policy_module_errors():
    env = make_torchrl_env(CARTPOLE, control_timestep=0.01, track_init=False)
    module = MPCPolicyModule(tiny_learned_policy())
    with pytest.raises(KeyError, match="no episode-start flag 'is_init'.*InitTracker"):
        module(env.reset())
    with pytest.raises(KeyError, match="no observation under 'pixels'"):
        MPCPolicyModule(tiny_learned_policy(), observation_key="pixels")(env.reset())
    with pytest.raises(TypeError, match="MPCPolicy"):
        MPCPolicyModule(lambda obs: obs)
    with pytest.raises(TypeError, match="does not wrap a single Gymnasium env"):
        true_model_module(SerialEnv(2, lambda: make_torchrl_env(CARTPOLE)), TINY)


# -- training from a replay buffer ------------------------------------------------------------------


def oscillator_episodes(n_episodes: int = 9, seed: int = 0):
    from mbrl_gym.data.episode import Episode

    trajectories = oscillator(n_episodes, 120, seed=seed)
    episodes = []
    for i, (obs, act) in enumerate(zip(trajectories.observations, trajectories.actions, strict=True)):
        flags = np.zeros(len(act), bool)
        episodes.append(Episode(obs, act, np.zeros(len(act)), flags, np.r_[flags[:-1], True], id=i))
    return trajectories, episodes


def assert_linear_system(obs: torch.Tensor, act: torch.Tensor, dt: float = 0.01):
    """Every step of every window follows x' = x + dt (A x + B u): real, unbroken transitions."""
    x, u = obs[..., :-1, :].double().numpy(), act.double().numpy()
    expected = x + dt * (x @ A.T + u @ B.T)
    np.testing.assert_allclose(obs[..., 1:, :].double().numpy(), expected, atol=1e-5)


def test_replay_buffer_windows_are_real_transitions_of_the_system():
    from mbrl_gym.data.torchrl_io import replay_buffer

    _, episodes = oscillator_episodes()
    torch.manual_seed(0)
    one = ReplayBufferSampler(replay_buffer(episodes, batch_size=8), dt=0.01)
    assert isinstance(one, WindowSource)  # what train_model(..., sampler=) takes
    obs, act = one.sample(3, 8, 1)
    assert obs.shape == (3, 8, 2, 2) and act.shape == (3, 8, 1, 1)
    assert_linear_system(obs, act)
    sliced = replay_buffer(episodes, batch_size=8, sampler=SliceSampler(num_slices=24, strict_length=True))
    for horizon in (1, 5, 20):
        obs, act = ReplayBufferSampler(sliced).sample(3, 8, horizon)
        assert obs.shape == (3, 8, horizon + 1, 2) and act.shape == (3, 8, horizon, 1)
        assert_linear_system(obs, act)
    with pytest.raises(ValueError, match="needs contiguous steps.*SliceSampler"):
        one.sample(3, 8, 5)
    with pytest.raises(ValueError, match="num_slices=24 .* needs n_members \\* batch_size = 32"):
        ReplayBufferSampler(sliced).sample(4, 8, 5)
    for e in episodes:
        e.id = None  # every step then carries episode -1: SliceSampler sees one long trajectory
    crossing = replay_buffer(episodes, batch_size=8, sampler=SliceSampler(num_slices=24, strict_length=True))
    with pytest.raises(ValueError, match="not contiguous trajectories"):
        ReplayBufferSampler(crossing).sample(3, 8, 40)
    with pytest.raises(TypeError, match="TorchRL ReplayBuffer"):
        ReplayBufferSampler(episodes)


@pytest.mark.parametrize("horizon", [1, 3])
def test_a_model_trained_from_replay_buffer_batches_learns_the_system(horizon):
    from mbrl_gym.data.torchrl_io import replay_buffer

    train, episodes = oscillator_episodes()
    test = oscillator(3, 120, seed=1)
    model_config = ModelConfig(hidden_sizes=(32, 32), n_members=3, dt=0.01)
    training = TrainingConfig(
        n_updates=300, eval_every=100, batch_size=64, learning_rate=3e-3, trajectory_horizon_s=0.2,
        multi_step_horizon=horizon, device="cpu",
    )  # fmt: skip
    sampler = SliceSampler(num_slices=3 * 64, strict_length=True) if horizon > 1 else None
    buffer = replay_buffer(episodes, batch_size=64, **({"sampler": sampler} if sampler else {}))
    calls = []
    rb_sampler = ReplayBufferSampler(buffer, dt=0.01)
    original = rb_sampler.sample
    rb_sampler.sample = lambda *args: calls.append(args) or original(*args)
    result = train_model(train, test, model_config, training, progress=False, sampler=rb_sampler)
    assert len(calls) == 300 and calls[0][:3] == (3, 64, horizon)
    untrained = DynamicsEnsemble(model_config, 2, 1)
    untrained.fit_statistics(*train.transitions())
    before = evaluate_model(untrained, test, 0.2)["trajectory_mse"]
    assert min(h["trajectory_mse"] for h in result.history) < 0.2 * before
    with pytest.raises(ValueError, match="data step 0.02 s differs from the model's dt 0.01 s"):
        train_model(train, test, model_config, training, progress=False, sampler=ReplayBufferSampler(buffer, dt=0.02))


def test_trajectories_from_collector_data_and_buffer_storage():
    from mbrl_gym.data.torchrl_io import to_tensordict

    train, episodes = oscillator_episodes(3)
    back = trajectories_from_tensordict(to_tensordict(episodes), dt=0.01)
    assert len(back.observations) == 3
    for ours, theirs in zip(back.observations + back.actions, train.observations + train.actions, strict=True):
        np.testing.assert_array_equal(ours, theirs)
    env = make_torchrl_env(CARTPOLE, control_timestep=0.01, time_limit_s=0.05)
    env.set_seed(0)
    steps = env.rollout(12, break_when_any_done=False)  # episodes of 5, 5 and the first 2 of a third
    split = trajectories_from_tensordict(steps, dt=0.01)
    assert [len(a) for a in split.actions] == [5, 5, 2]
    reference = cartpole()
    reference.reset(seed=0)
    first = [reference.reset()[0]] + [reference.step(a)[0] for a in split.actions[0]]
    np.testing.assert_array_equal(split.observations[0], np.array(first))
    with pytest.raises(ValueError, match="no steps"):
        trajectories_from_tensordict(steps[0], dt=0.01)
