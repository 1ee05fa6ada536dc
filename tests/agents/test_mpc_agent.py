import json
import os
import signal
import subprocess
import sys
import time

import gymnasium as gym
import numpy as np
import pytest
import torch

from mbrl_gym.agents import AgentConfig, MPCAgent, ValueConfig, fit_value, load_value
from mbrl_gym.agents.exploration import ColoredNoisePolicy
from mbrl_gym.agents.mpc_agent import _RANDOM_STREAM, _VALUE_STREAM
from mbrl_gym.data import TransitionLogger, load_episodes
from mbrl_gym.data.wrappers import derive_seed
from mbrl_gym.envs.task_spec import get_task_spec
from mbrl_gym.models import ModelConfig, load_model
from mbrl_gym.models.data import Trajectories
from mbrl_gym.models.trainer import evaluate_model
from mbrl_gym.planning import planner_preset

TASK = "cartpole-swingup"


def tiny(**overrides):
    """Half-second episodes, a small ensemble and planner: a round takes about a second."""
    base = dict(
        task=TASK,
        time_limit_s=0.5,
        updates_per_round=40,
        validation_block_s=0.1,
        model=ModelConfig(hidden_sizes=(32, 32), n_members=2),
        planner=planner_preset(TASK, n_particles=16, horizon_s=0.2),
        seed=3,
    )
    return AgentConfig(**{**base, **overrides})


@pytest.fixture(autouse=True)
def one_thread():
    # Bit-identical reruns need the same matmul blocking: one thread here and in the killed subprocess.
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    out = tmp_path_factory.mktemp("agent") / "run"
    agent = MPCAgent(TASK, tiny(), out_dir=out, verbose=0)
    agent.learn(150)
    return agent, out


def same_episodes(a, b):
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x.observations, y.observations)
        np.testing.assert_array_equal(x.actions, y.actions)
        np.testing.assert_array_equal(x.rewards, y.rewards)


def same_weights(a, b):
    for (name, x), (_, y) in zip(a.state_dict().items(), b.state_dict().items(), strict=True):
        assert torch.equal(x, y), name


def test_rounds_act_keep_and_retrain(trained):
    agent, out = trained
    # One random episode, then one MPC episode per round until 150 steps: 3 episodes of 50 steps.
    assert [len(e) for e in agent.episodes] == [50, 50, 50]
    assert [e.metadata["round"] for e in agent.episodes] == [0, 1, 2]
    assert agent.num_timesteps == 150
    assert [r["transitions"] for r in agent.rounds] == [50, 100, 150]
    assert all(r["model_updates"] == 40 for r in agent.rounds)
    assert agent.rounds[1]["replan_time_s"] and agent.rounds[1]["reward_discrepancy"]
    # The kept data are what the simulator does: replaying the actions from the seed reproduces them.
    env = gym.make("mbrl_gym/cartpole-swingup-v0", control_timestep=0.01, time_limit_s=0.5)
    for episode in agent.episodes:
        obs, _ = env.reset(seed=episode.seed)
        np.testing.assert_allclose(obs, episode.observations[0], atol=1e-6)
        for t, action in enumerate(episode.actions):
            obs, reward, *_ = env.step(action)
            np.testing.assert_allclose(obs, episode.observations[t + 1], atol=1e-5)
            assert reward == pytest.approx(episode.rewards[t], abs=1e-6)
    env.close()
    # The run folder: a Minari dataset of every episode, each round's model, the plot, TensorBoard.
    stored = load_episodes(out / "dataset" / f"mbrl_gym/{TASK}-mpc-agent-v0")
    same_episodes(list(stored), agent.episodes)
    assert (out / "rounds" / "round_002" / "model" / "model.pt").exists()
    assert (out / "scores.png").stat().st_size > 0
    assert list((out / "tensorboard").rglob("events.out.tfevents.*"))


def test_predict_save_load_and_evaluate_policy(trained, tmp_path):
    from stable_baselines3.common.evaluation import evaluate_policy

    agent, out = trained
    obs = agent.episodes[-1].observations[:3]
    action, _ = agent.predict(obs[0], episode_start=np.ones(1, bool))
    assert action.shape == (1,) and -1 <= float(action[0]) <= 1
    path = agent.save(tmp_path / "agent")
    assert path.suffix == ".zip"
    loaded = MPCAgent.load(path)
    same_weights(loaded.model, agent.model)
    # A loaded agent plans from its own seed: two loads act alike.
    runs = []
    for fresh in (MPCAgent.load(path), MPCAgent.load(path)):
        runs.append([fresh.predict(o, episode_start=np.array([i == 0]))[0] for i, o in enumerate(obs)])
    np.testing.assert_array_equal(runs[0], runs[1])
    from_folder = MPCAgent.load(out)
    same_weights(from_folder.model, agent.model)
    env = gym.make("mbrl_gym/cartpole-swingup-v0", control_timestep=0.01, time_limit_s=0.3)
    mean, _ = evaluate_policy(loaded, env, n_eval_episodes=1)
    assert np.isfinite(mean)
    (tmp_path / "bad.zip").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="is not a saved MPCAgent"):
        MPCAgent.load(tmp_path / "bad.zip")


def test_sb3_callbacks_see_every_step(tmp_path):
    from stable_baselines3.common.callbacks import CallbackList, CheckpointCallback, EvalCallback

    logger = TransitionLogger()
    eval_env = gym.make("mbrl_gym/cartpole-swingup-v0", control_timestep=0.01, time_limit_s=0.2)
    evaluation = EvalCallback(eval_env, eval_freq=30, n_eval_episodes=1, log_path=str(tmp_path), verbose=0)
    checkpoints = CheckpointCallback(save_freq=60, save_path=str(tmp_path / "checkpoints"), name_prefix="agent")
    agent = MPCAgent(TASK, tiny(), verbose=0)
    agent.learn(150, callback=CallbackList([logger, evaluation, checkpoints]))
    # The transition logger recorded exactly the agent's data.
    recorded = logger.episodes()
    same_episodes(recorded, agent.episodes)
    # Every 30 steps: random actions at step 30 (no model yet), MPC with the latest model after.
    np.testing.assert_array_equal(np.load(tmp_path / "evaluations.npz")["timesteps"], [30, 60, 90, 120, 150])
    assert sorted(p.name for p in (tmp_path / "checkpoints").iterdir()) == ["agent_120_steps.zip", "agent_60_steps.zip"]

    def stop_at_70(local_vars, global_vars):
        return local_vars["self"].num_timesteps < 70

    stopped = MPCAgent(TASK, tiny(), verbose=0)
    stopped.learn(1000, callback=stop_at_70)
    assert [len(e) for e in stopped.episodes] == [50]  # the interrupted second episode is not kept
    assert stopped.num_timesteps == 50


def test_a_callback_that_stops_at_an_episodes_end_keeps_it_and_leaves_its_training(tmp_path):
    def stop_after_the_first_mpc_episode(local_vars, global_vars):
        agent = local_vars["self"]
        return not (agent.rounds and local_vars["dones"][0])

    out = tmp_path / "run"
    stopped = MPCAgent(TASK, tiny(), out_dir=out, verbose=0)
    stopped.learn(1000, callback=stop_after_the_first_mpc_episode)
    assert [len(e) for e in stopped.episodes] == [50, 50] and stopped.num_timesteps == 100
    assert len(stopped.rounds) == 1  # the MPC episode is kept, its round not trained
    assert len(list(load_episodes(out / "dataset" / f"mbrl_gym/{TASK}-mpc-agent-v0"))) == 2
    # The next learn trains that round first; the run ends as an uninterrupted one does.
    resumed = MPCAgent(TASK, tiny(), out_dir=out, verbose=0)
    resumed.learn(150)
    uninterrupted = MPCAgent(TASK, tiny(), verbose=0)
    uninterrupted.learn(150)
    same_episodes(resumed.episodes, uninterrupted.episodes)
    same_weights(resumed.model, uninterrupted.model)


def test_a_rerun_continues_and_another_config_is_refused(trained, tmp_path):
    agent, out = trained
    again = MPCAgent(TASK, tiny(), out_dir=out, verbose=0)
    assert again.num_timesteps == 150 and len(again.rounds) == 3
    same_weights(again.model, agent.model)
    again.learn(150)  # nothing left to do
    assert len(again.episodes) == 3
    with pytest.raises(ValueError, match=r"another config \(agent.seed: 3 -> 4\)"):
        MPCAgent(TASK, tiny(seed=4), out_dir=out, verbose=0)


def test_records_leave_out_empty_angle_dims_and_keep_a_tasks_angles(trained):
    _, out = trained
    record = json.loads((out / "config.json").read_text())
    assert "angle_dims" not in record["agent"]["model"]  # so folders made before angle_dims still resume
    reacher = AgentConfig(task="reacher-hard").resolved()
    assert reacher.model is not None and reacher.model.angle_dims == (0,)  # the shoulder, from the task
    assert reacher.to_dict()["model"]["angle_dims"] == (0,)
    assert AgentConfig.from_dict(json.loads(json.dumps(reacher.to_dict()))) == reacher


def test_an_initial_dataset_replaces_the_random_episodes(trained, tmp_path):
    agent, out = trained
    started = MPCAgent(TASK, tiny(), init_dataset=out / "dataset" / f"mbrl_gym/{TASK}-mpc-agent-v0", verbose=0)
    assert len(started.episodes) == 3 and started.num_timesteps == 0
    started.learn(50)
    assert [e.metadata["round"] for e in started.episodes] == [0, 0, 0, 1]
    assert started.num_timesteps == 50
    # A round's row lists the episodes the agent ran: none in round 0, whose data were given.
    assert [r["episodes"] for r in started.rounds] == [[], [3]] and started.rounds[0]["scores"] == []
    assert [e.id for e in started.own_episodes()] == [3]  # the dataset's three are not its own


def test_a_run_folder_started_from_a_dataset_loads(trained, tmp_path):
    # distill --agent loads a folder this way: the demo's agent starts from its collected dataset.
    _, out = trained
    dataset = out / "dataset" / f"mbrl_gym/{TASK}-mpc-agent-v0"
    started = MPCAgent(TASK, tiny(), out_dir=tmp_path / "from-data", init_dataset=dataset, verbose=0)
    started.learn(1)
    loaded = MPCAgent.load(tmp_path / "from-data", verbose=0)
    assert loaded.init_dataset == str(dataset) and len(loaded.episodes) == 4
    same_weights(loaded.model, started.model)
    observation = started.episodes[-1].observations[0]
    np.testing.assert_array_equal(loaded.predict(observation)[0], started.predict(observation)[0])


def episodes_data(episodes):
    return Trajectories([e.observations for e in episodes], [e.actions for e in episodes], 0.01)


def test_an_init_model_is_where_the_first_training_starts(trained, tmp_path):
    _, out = trained
    dataset = out / "dataset" / f"mbrl_gym/{TASK}-mpc-agent-v0"
    init = out / "rounds" / "round_002" / "model"
    start, _ = load_model(init)
    config = tiny(model=None, updates_per_round=20)  # the model comes from the init model, not Table 1's preset
    agent = MPCAgent(TASK, config, out_dir=tmp_path / "run", init_dataset=dataset, init_model=init, verbose=0)
    assert agent.config.model == start.config
    agent.learn(0)  # round 0 only: the training on the dataset
    history = json.loads((tmp_path / "run" / "rounds" / "round_000" / "model" / "metrics.json").read_text())["history"]
    # Validated before its first update: the init model's own error on the agent's held-out blocks (10 steps, one
    # in 5), measured here independently with its statistics refitted to the training blocks as the trainer does.
    train, test = episodes_data(agent.episodes).holdout_blocks(10, 5)
    start.refit_statistics(*train.transitions())
    expected = evaluate_model(start, test, agent.config.training.trajectory_horizon_s)["trajectory_mse"]
    assert history[0]["update"] == 0 and history[0]["trajectory_mse"] == pytest.approx(expected, rel=1e-5)
    assert MPCAgent.load(tmp_path / "run", verbose=0).init_model == str(init)  # the folder remembers it
    fresh = MPCAgent(TASK, tiny(updates_per_round=20), out_dir=tmp_path / "fresh", init_dataset=dataset, verbose=0)
    fresh.learn(0)
    fresh_history = json.loads((tmp_path / "fresh" / "rounds" / "round_000" / "model" / "metrics.json").read_text())
    assert fresh_history["history"][0]["update"] > 0  # a fresh ensemble has nothing to validate before training


def test_init_model_of_another_task_or_configuration_is_named(trained, tmp_path):
    from mbrl_gym.models import DynamicsEnsemble, save_model

    _, out = trained
    init = out / "rounds" / "round_002" / "model"
    with pytest.raises(ValueError, match=r"AgentConfig.model is .* but init_model .* leave AgentConfig.model unset"):
        MPCAgent(TASK, tiny(model=ModelConfig(hidden_sizes=(16,), n_members=2)), init_model=init, verbose=0)
    walker = DynamicsEnsemble(ModelConfig(hidden_sizes=(8,), n_members=1), 24, 6)
    save_model(walker, tmp_path / "walker.pt", {"task": "walker-walk"})
    with pytest.raises(ValueError, match="is a model of walker-walk; this agent runs cartpole-swingup"):
        MPCAgent(TASK, tiny(model=None), init_model=tmp_path / "walker.pt", verbose=0)
    save_model(walker, tmp_path / "nameless.pt", {})
    with pytest.raises(ValueError, match=r"maps \(24, 6\) observations and actions; cartpole-swingup has \(5, 1\)"):
        MPCAgent(TASK, tiny(model=None), init_model=tmp_path / "nameless.pt", verbose=0)
    with pytest.raises(FileNotFoundError):
        MPCAgent(TASK, tiny(model=None), init_model=tmp_path / "missing", verbose=0)


def test_own_data_fraction_gives_the_agents_episodes_their_share_of_each_batch(trained):
    _, out = trained
    dataset = out / "dataset" / f"mbrl_gym/{TASK}-mpc-agent-v0"
    agent = MPCAgent(TASK, tiny(own_data_fraction=0.5), init_dataset=dataset, verbose=0)
    assert agent._mixture(10) is None  # nothing of its own yet: round 0 trains on the dataset alone
    agent.learn(50)
    assert [e.metadata["round"] for e in agent.episodes] == [0, 0, 0, 1] and len(agent.rounds) == 2
    mixture = agent._mixture(10)  # round 1's windows (blocks of 10 steps, one in 5 held out)
    assert mixture is not None
    sampler, test_shares = mixture
    assert sampler.counts(512) == [256, 256] and [w for _, w in test_shares] == [0.5, 0.5]
    # The groups hold the pooled split's segments, the dataset's first: only the odds of each group change.
    train, test = episodes_data(agent.episodes).holdout_blocks(10, 5)
    given_train, given_test = episodes_data(agent.episodes[:3]).holdout_blocks(10, 5)
    np.testing.assert_array_equal(sampler.sources[0].obs.numpy(), np.concatenate(given_train.observations))
    pooled = torch.cat([source.obs for source in sampler.sources])
    np.testing.assert_array_equal(pooled.numpy(), np.concatenate(train.observations))
    np.testing.assert_array_equal(
        np.concatenate(test_shares[0][0].observations), np.concatenate(given_test.observations)
    )
    pooled_test = np.concatenate([o for part, _ in test_shares for o in part.observations])
    np.testing.assert_array_equal(pooled_test, np.concatenate(test.observations))
    # Round 1 kept the model best on the two groups' held-out blocks weighted by their shares, not pooled.
    horizon_s = agent.config.training.trajectory_horizon_s
    errors = [evaluate_model(agent.model, part, horizon_s)["trajectory_mse"] for part, _ in test_shares]
    assert agent.rounds[1]["model_trajectory_mse"] == pytest.approx(0.5 * errors[0] + 0.5 * errors[1], rel=1e-5)
    with pytest.raises(ValueError, match="no init_dataset is given"):
        MPCAgent(TASK, tiny(own_data_fraction=0.5), verbose=0)
    with pytest.raises(ValueError, match="strictly between 0 and 1, got 1.0"):
        tiny(own_data_fraction=1.0)


def test_bad_inputs_are_named():
    with pytest.raises(ValueError, match="unknown task"):
        AgentConfig(task="cartpole-swingupp")
    with pytest.raises(ValueError, match="the environment runs walker-walk"):
        MPCAgent(gym.make("mbrl_gym/walker-walk-v0"), tiny())
    with pytest.raises(ValueError, match="no data"):
        MPCAgent(TASK, tiny(initial_episodes=0))
    untrained = MPCAgent(TASK, tiny())  # acts at random, as its first round does
    actions = np.stack([untrained.predict(np.zeros(5, np.float32))[0] for _ in range(200)])
    assert actions.min() >= -1 and actions.max() <= 1 and actions.std() > 0.5
    with pytest.raises(TypeError, match="mbrl_gym suite environment"):
        MPCAgent(gym.make("Pendulum-v1"), tiny())
    with pytest.raises(ValueError, match="not a whole multiple"):
        MPCAgent(TASK, tiny(control_dt=0.03))


@pytest.mark.slow
def test_a_learn_process_killed_with_sigkill_resumes_to_the_same_data_and_model(tmp_path):
    reference = MPCAgent(TASK, tiny(), out_dir=tmp_path / "reference", verbose=0)
    reference.learn(200)
    out = tmp_path / "killed"
    code = (
        "import sys, torch; torch.set_num_threads(1); from mbrl_gym.agents import MPCAgent; "
        "from tests.agents.test_mpc_agent import tiny; "
        f"MPCAgent('{TASK}', tiny(), out_dir=sys.argv[1], verbose=0).learn(200)"
    )
    args = [sys.executable, "-c", code, str(out)]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": os.getcwd()}
    process = subprocess.Popen(args, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 300
    # Kill it once round 1's training has written a checkpoint: mid-training, with episodes 0-1 kept.
    state = out / "rounds" / "round_001" / "model" / "training_state.pt"
    while time.monotonic() < deadline and process.poll() is None and not state.exists():
        time.sleep(0.01)
    process.send_signal(signal.SIGKILL)
    assert state.exists(), process.stderr.read().decode()[-2000:]
    process.wait(timeout=30)
    assert process.returncode == -signal.SIGKILL, process.stderr.read().decode()[-2000:]
    resumed = MPCAgent(TASK, tiny(), out_dir=out, verbose=0)
    resumed.learn(200)
    same_episodes(resumed.episodes, reference.episodes)
    same_weights(resumed.model, reference.model)
    assert [r["model_trajectory_mse"] for r in resumed.rounds] == [r["model_trajectory_mse"] for r in reference.rounds]
    assert json.loads((out / "agent_state.json").read_text())["num_timesteps"] == 200


def test_learn_command(tmp_path, capsys):
    from mbrl_gym.cli import main

    out = tmp_path / "run"
    args = ["learn", "--task", TASK, "--timesteps", "60", "--time-limit-s", "0.3", "--updates-per-round", "20"]
    args += ["--n-particles", "8", "--out", str(out), "--no-progress", "--threads", "1"]
    assert main(args) == 0
    printed = capsys.readouterr().out
    assert "30 steps" in printed and "(random)" in printed and "(MPC, model of round 0)" in printed
    assert (out / "scores.png").exists()
    assert main([*args[:-5], "--seed", "1", "--out", str(out), "--no-progress"]) == 2
    assert "another config (agent.seed: 0 -> 1)" in capsys.readouterr().err


def test_learn_command_from_a_dataset_and_a_model(trained, tmp_path, capsys):
    from mbrl_gym.cli import main

    _, out = trained
    dataset = out / "dataset" / f"mbrl_gym/{TASK}-mpc-agent-v0"
    init = out / "rounds" / "round_002" / "model"
    run = tmp_path / "run"
    args = ["learn", "--task", TASK, "--timesteps", "30", "--time-limit-s", "0.3", "--updates-per-round", "20"]
    args += ["--init-dataset", str(dataset), "--init-model", str(init), "--own-data-fraction", "0.5"]
    args += [
        "--lr-warmup",
        "10",
        "--weight-averaging",
        "0.9",
        "--n-particles",
        "8",
        "--out",
        str(run),
        "--no-progress",
        "--threads",
        "1",
    ]
    assert main(args) == 0
    record = json.loads((run / "config.json").read_text())
    assert record["init_model"] == str(init) and record["agent"]["own_data_fraction"] == 0.5
    assert record["agent"]["training"]["warmup_updates"] == 10
    assert record["agent"]["training"]["weight_averaging"] == 0.9
    assert record["agent"]["model"]["hidden_sizes"] == [32, 32]  # the init model's, not Table 1's
    history = json.loads((run / "rounds" / "round_000" / "model" / "metrics.json").read_text())["history"]
    assert history[0]["update"] == 0  # continued from the init model
    assert "(MPC, model of round 0)" in capsys.readouterr().out


def test_one_time_step_sets_the_control_replan_and_model_steps(tmp_path):
    config = tiny(updates_per_round=5).with_time_step(0.02)
    assert config.control_dt == config.model.dt == config.planner.replan_interval_s == config.planner.dynamics_dt
    agent = MPCAgent(TASK, config, out_dir=tmp_path / "run", verbose=0)
    agent.learn(50)
    # 0.5 s episodes at 0.02 s: 25 recorded steps each, and the policy plans at the model's step.
    assert [len(e) for e in agent.episodes] == [25, 25]
    assert agent.control_dt == 0.02 and agent.model.dt == 0.02


def test_learn_keep_last_trains_every_update_and_keeps_the_final_weights(tmp_path):
    from mbrl_gym.cli import main

    out = tmp_path / "run"
    args = ["learn", "--task", TASK, "--timesteps", "30", "--time-limit-s", "0.3", "--updates-per-round", "20"]
    assert main([*args, "--keep", "last", "--out", str(out), "--no-progress", "--threads", "1"]) == 0
    state = json.loads((out / "agent_state.json").read_text())
    assert [(r["model_updates"], r["model_best_update"]) for r in state["rounds"]] == [(20, 20)]
    saved = json.loads((out / "config.json").read_text())["agent"]["training"]
    assert saved["keep"] == "last" and saved["patience"] is None


def test_learn_step_s_conflicting_with_control_dt_is_named(tmp_path, capsys):
    from mbrl_gym.cli import main

    args = ["learn", "--task", TASK, "--timesteps", "10", "--step-s", "0.02", "--control-dt", "0.01"]
    assert main([*args, "--out", str(tmp_path / "run"), "--no-progress"]) == 2
    assert "--step-s 0.02 sets the control step too" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()


def test_distill_command_distils_the_agents_planner(trained, tmp_path, capsys):
    from stable_baselines3 import TD3

    from mbrl_gym.cli import main

    _, out = trained
    args = ["distill", "--agent", str(out), "--out", str(tmp_path / "student"), "--iterations", "1"]
    args += ["--bc-episodes", "1", "--eval-episodes", "1", "--no-progress", "--threads", "1"]
    assert main(args) == 0
    printed = capsys.readouterr().out
    assert "the student's score after each fit" in printed and "faster than the planner's" in printed
    student = TD3.load(tmp_path / "student" / "student.zip")  # SB3 alone loads it and acts
    action, _ = student.predict(np.zeros(5, np.float32), deterministic=True)
    assert action.shape == (1,) and -1 <= float(action[0]) <= 1


def test_each_round_reports_the_previous_models_error_on_the_episodes_it_planned(trained):
    from mbrl_gym.models.checkpoint import load_model
    from mbrl_gym.models.data import Trajectories
    from mbrl_gym.models.trainer import evaluate_model

    agent, out = trained
    assert agent.rounds[0]["newest_trajectory_mse"] is None  # the random episode had no model behind it
    for r in (1, 2):
        planner_model, _ = load_model(out / "rounds" / f"round_{r - 1:03d}" / "model" / "model.pt")
        planned = agent.episodes[r]  # round r's MPC episode, planned with round r - 1's model
        newest = Trajectories([planned.observations], [planned.actions], agent.control_dt)
        expected = evaluate_model(planner_model, newest, agent.config.training.trajectory_horizon_s)
        assert agent.rounds[r]["newest_trajectory_mse"] == pytest.approx(expected["trajectory_mse"], rel=1e-6)


def test_validation_every_zero_trains_on_all_data_and_keeps_the_final_weights(tmp_path):
    from mbrl_gym.models.checkpoint import load_model

    agent = MPCAgent(TASK, tiny(validation_every=0, updates_per_round=20), out_dir=tmp_path / "run", verbose=0)
    assert agent.config.training.keep == "last" and agent.config.training.patience is None
    agent.learn(100)
    assert [(r["model_updates"], r["model_best_update"]) for r in agent.rounds] == [(20, 20), (20, 20)]
    for r, transitions in ((0, 50), (1, 100)):  # every transition trained, none held out
        _, meta = load_model(tmp_path / "run" / "rounds" / f"round_{r:03d}" / "model" / "model.pt")
        assert meta["train_transitions"] == transitions and meta["test_transitions"] == transitions
    with pytest.raises(ValueError, match="validation_every = 0 holds out no data"):
        tiny(validation_every=0, training=agent.config.training.replace(keep="best", patience=2))
    with pytest.raises(ValueError, match="or 0 to hold none out"):
        tiny(validation_every=1)


def test_initial_noise_beta_colours_the_random_episodes_actions(tmp_path):
    agent = MPCAgent(TASK, tiny(initial_noise_beta=2.0, time_limit_s=1.0), out_dir=tmp_path / "run", verbose=0)
    agent.learn(100)  # the random episode and its model
    (episode,) = agent.episodes
    steps = len(episode.actions)
    expected = ColoredNoisePolicy(
        agent.spec.action_low, agent.spec.action_high, 2.0, steps, derive_seed(3, _RANDOM_STREAM, 0)
    )
    np.testing.assert_array_equal(episode.actions, np.stack([expected.predict(None)[0] for _ in range(steps)]))
    record = json.loads((tmp_path / "run" / "config.json").read_text())
    assert record["agent"]["initial_noise_beta"] == 2.0
    assert "initial_noise_beta" not in tiny().to_dict()  # folders made before it still resume
    with pytest.raises(ValueError, match="initial_noise_beta must be >= 0"):
        tiny(initial_noise_beta=-1.0)


def valued(**overrides):
    """``tiny`` with a small terminal value refitted every round and a planner shortened for it."""
    value = ValueConfig(hidden_sizes=(16,), n_members=2, n_updates=30, target_period=10, batch_size=32)
    return tiny(value=value, planner=planner_preset(TASK, n_particles=16, horizon_s=0.1), **overrides)


@pytest.fixture(scope="module")
def valued_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("valued") / "run"
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # as one_thread does (a module fixture is set up before it): reruns compare with it
    try:
        agent = MPCAgent(TASK, valued(), out_dir=out, verbose=0)
        agent.learn(150)
    finally:
        torch.set_num_threads(threads)
    return agent, out


def test_a_terminal_value_is_refitted_every_round_and_planned_with(valued_run):
    agent, out = valued_run
    assert len(agent.rounds) == 3
    for row in agent.rounds:
        assert (out / "rounds" / f"round_{row['round']:03d}" / "value.pt").exists()
        assert np.isfinite(row["value_td_error_rms"]) and row["value_min"] <= row["value_max"]
    # Round 0's value is fit_value's on the random episode, with the task's reward at the model step.
    first = load_value(out / "rounds" / "round_000" / "value.pt")
    data = Trajectories([agent.episodes[0].observations], [agent.episodes[0].actions], 0.01)
    seed = derive_seed(3, _VALUE_STREAM, 0) % 2**31
    direct = fit_value(data, reward=get_task_spec(TASK).reward, config=agent.config.value.replace(seed=seed)).value
    same_weights(first, direct)
    # The planner sums the rewards with V's discount and adds V at the horizon.
    planner = agent.policy.planners[0]
    assert planner.config.discount == agent.value.discount == 0.99
    assert planner.terminal_value == agent.value.terminal_value
    assert MPCAgent.load(out).value is not None
    same_weights(MPCAgent.load(out).value, agent.value)


def test_a_terminal_value_run_resumes_and_saves_like_an_uninterrupted_one(valued_run, tmp_path):
    def stop_after_the_first_mpc_episode(local_vars, global_vars):
        agent = local_vars["self"]
        return not (agent.rounds and local_vars["dones"][0])

    out = tmp_path / "run"
    MPCAgent(TASK, valued(), out_dir=out, verbose=0).learn(1000, callback=stop_after_the_first_mpc_episode)
    resumed = MPCAgent(TASK, valued(), out_dir=out, verbose=0)
    resumed.learn(150)
    uninterrupted, _ = valued_run
    same_episodes(resumed.episodes, uninterrupted.episodes)
    same_weights(resumed.value, uninterrupted.value)
    loaded = MPCAgent.load(uninterrupted.save(tmp_path / "agent"))
    same_weights(loaded.value, uninterrupted.value)
    obs = uninterrupted.episodes[-1].observations[0]
    np.testing.assert_array_equal(
        loaded.predict(obs, episode_start=np.ones(1, bool))[0],
        MPCAgent.load(tmp_path / "agent.zip").predict(obs, episode_start=np.ones(1, bool))[0],
    )
    # Without a value the record has no "value" key, so folders made before it still resume.
    assert "value" not in tiny().to_dict() and valued().to_dict()["value"]["n_updates"] == 30


def test_learn_command_terminal_value(tmp_path, capsys):
    from mbrl_gym.cli import main

    out = tmp_path / "run"
    args = ["learn", "--task", TASK, "--timesteps", "100", "--time-limit-s", "0.5", "--updates-per-round", "20"]
    args += ["--n-particles", "8", "--n-iterations", "2", "--horizon-s", "0.1", "--terminal-value"]
    args += ["--value-updates", "20", "--clip-limits", "--multi-step-horizon", "3", "--elite-mean", "--unit-pairs"]
    assert main([*args, "--no-progress", "--threads", "1", "--out", str(out)]) == 0
    record = json.loads((out / "config.json").read_text())["agent"]
    assert record["value"]["n_updates"] == 20 and record["planner"]["horizon_s"] == 0.1
    assert record["planner"]["n_iterations"] == 2 and record["planner"]["n_particles"] == 8
    assert record["planner"]["argmax"] is False
    assert record["clip_position_limits"] and record["model"]["position_limits"] == [[0, -1.8, 1.8]]
    assert record["project_unit_pairs"] and record["model"]["unit_pairs"] == [[1, 2]]
    assert record["training"]["multi_step_horizon"] == 3 and record["training"]["n_updates"] == 20
    model, _ = load_model(out / "rounds" / "round_001" / "model")
    assert model.config.position_limits == ((0, -1.8, 1.8),)
    assert (out / "rounds" / "round_001" / "value.pt").exists()


def test_own_data_too_short_for_a_held_out_block_trains_whole_and_the_dataset_validates(trained):
    _, out = trained
    dataset = out / "dataset" / f"mbrl_gym/{TASK}-mpc-agent-v0"
    agent = MPCAgent(TASK, tiny(own_data_fraction=0.25), init_dataset=dataset, verbose=0)
    short = agent.episodes[0]
    # A 30-step own episode after 3 given ones holds out block (b + 3) % 5 == 0, b = 2; after 1 it would need b = 4.
    own = type(short)(
        observations=short.observations[:31],
        actions=short.actions[:30],
        rewards=short.rewards[:30],
        terminations=short.terminations[:30],
        truncations=short.truncations[:30],
        metadata={"round": 1},
    )
    agent.episodes = [agent.episodes[0], own]  # after 1 given one
    mixture = agent._mixture(10)
    assert mixture is not None
    sampler, test_shares = mixture
    assert len(sampler.sources[1].obs) == 31  # all of it trains
    assert len(test_shares) == 1 and test_shares[0][1] == 1.0  # the dataset's blocks validate alone
    agent.episodes = [agent.episodes[0]] * 3 + [own]  # after 3 given ones: its block 2 is held out
    sampler, test_shares = agent._mixture(10)
    assert [w for _, w in test_shares] == [0.75, 0.25] and len(sampler.sources[1].obs) < 31


def test_learn_plans_with_the_reward_options_and_records_them(tmp_path, capsys):
    from mbrl_gym.cli import main

    out = tmp_path / "run"
    args = ["learn", "--task", "finger-spin", "--timesteps", "20", "--time-limit-s", "0.1", "--updates-per-round", "5"]
    args += ["--n-particles", "8", "--reward-option", "spin_velocity=20", "--out", str(out), "--no-progress"]
    assert main([*args, "--threads", "1"]) == 0
    assert "(MPC, model of round 0)" in capsys.readouterr().out
    agent = MPCAgent.load(out, verbose=0)
    assert agent.config.planner.reward_options == {"spin_velocity": 20.0}
    assert agent.planning_reward.options == {"spin_velocity": 20.0} and agent.planning_reward.spin_velocity == 20.0
    # The episodes keep the environment's own reward (dm_control's 15 rad/s surrogate), not the planner's.
    assert agent.spec.reward.options == {} and agent.predict(agent.episodes[-1].observations[0])[0].shape == (2,)
