"""The collection end to end: Minari round trip, exact replay in the simulator, determinism, resume, errors."""

import json
import shutil

import gymnasium as gym
import minari
import numpy as np
import pytest
import torch
from stable_baselines3 import SAC
from stable_baselines3.common.callbacks import BaseCallback

import mbrl_gym.data.collection as collect_module
from mbrl_gym.cli import main
from mbrl_gym.data import CollectConfig, Collector, collect, derive_seed, load_episodes, plan_collection
from mbrl_gym.data.rollout import CorrelatedNoise

from .conftest import TINY, tiny_config

STEPS = 10  # per episode


def test_the_dataset_round_trips_through_minari_with_its_metadata(tiny_collection, monkeypatch):
    config, result = tiny_collection
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(result.out_dir / "minari"))
    dataset = minari.load_dataset("mbrl_gym/cartpole-swingup-sac-v0")
    assert dataset.total_episodes == 9 and dataset.total_steps == 90
    episode = dataset[4]
    assert episode.observations.shape == (STEPS + 1, 5) and episode.observations.dtype == np.float32
    assert episode.actions.shape == (STEPS, 1)
    assert not episode.terminations.any() and episode.truncations.tolist() == [False] * 9 + [True]
    assert episode.infos["state"].shape == (STEPS + 1, 7) and episode.infos["state"].dtype == np.float64
    assert episode.infos["dense_reward"].shape == episode.infos["task_reward"].shape == (STEPS,)
    assert episode.infos["snapshot"].tolist() == [1] * (STEPS + 1)  # episodes 3..5 are snapshot 1's
    attrs = next(dataset.storage.get_episode_metadata([4]))
    assert attrs["snapshot"] == 1 and attrs["snapshot_step"] == result.snapshots[1]["timestep"]
    assert attrs["seed"] == derive_seed(3, 1, 1, 1)

    meta = dataset.storage.metadata["mbrl_gym"]
    plan = plan_collection(config)
    assert meta["task"] == "cartpole-swingup" and meta["env_id"] == "mbrl_gym/cartpole-swingup-v0"
    assert meta["control_dt"] == 0.05 and meta["physics_dt"] == 0.01 and meta["episode_steps"] == STEPS
    assert meta["snapshot_steps"] == list(plan.snapshot_steps) == [s["timestep"] for s in meta["snapshots"]]
    assert meta["hyperparameters"]["learning_starts"] == 40
    assert meta["hyperparameters"]["policy_kwargs"]["net_arch"] == [16, 16]
    assert meta["seeds"]["seed"] == 3 and meta["versions"]["stable-baselines3"]
    assert meta["collect_config"] == config.comparable()
    assert meta["rollout_noise"] == {"std": 0.0, "correlation_s": 0.0} and meta["snapshots_from"] is None
    assert all(np.isfinite(s["mean_return"]) for s in meta["snapshots"])
    # Minari's normalised score with the stored reference scores is mbrl_gym's score / 1000.
    score = minari.get_normalized_score(dataset, np.array([episode.rewards.sum()]))[0] * 1000
    assert score == pytest.approx(attrs["score"])
    env = dataset.recover_environment()
    assert env.unwrapped.control_dt == 0.05 and env.unwrapped.max_episode_steps == STEPS


def test_every_stored_step_replays_exactly_in_the_simulator(tiny_collection):
    _, result = tiny_collection
    data = load_episodes(result.out_dir)
    env = gym.make("mbrl_gym/cartpole-swingup-v0", control_timestep=0.05, time_limit_s=0.5)
    base = env.unwrapped
    reward_fn = base.spec_task.reward
    for episode in data:
        obs, _ = env.reset(seed=episode.seed)
        np.testing.assert_array_equal(obs, episode.observations[0])
        np.testing.assert_array_equal(base.get_state(), episode.states[0])
        for t in range(len(episode)):
            base.set_state(episode.states[t])
            obs, reward, terminated, truncated, info = env.step(episode.actions[t])
            np.testing.assert_array_equal(obs, episode.observations[t + 1])
            np.testing.assert_array_equal(base.get_state(), episode.states[t + 1])
            assert reward == episode.rewards[t] == episode.infos["dense_reward"][t]
            assert info["task_reward"] == episode.infos["task_reward"][t]
            assert (terminated, truncated) == (episode.terminations[t], episode.truncations[t])
        # The env computes rewards from the float64 observation; the stored ones are float32.
        recomputed = reward_fn(episode.observations[1:].astype(np.float64), episode.actions)
        np.testing.assert_allclose(recomputed, episode.infos["dense_reward"], atol=1e-6)
        assert episode.metadata["score"] == pytest.approx(episode.rewards.sum() * 1000 / STEPS)
    env.close()


def test_each_episode_was_acted_by_its_snapshot_with_sampled_actions(tiny_collection):
    _, result = tiny_collection
    data = load_episodes(result.out_dir)
    policies = [SAC.load(result.out_dir / s["path"]) for s in result.snapshots]
    for episode in (data[0], data[4], data[8]):
        j = episode.id % 3

        def replay(policy, deterministic=False, episode=episode, j=j):
            torch.manual_seed(derive_seed(3, 2, episode.snapshot, j))
            return np.stack([policy.predict(o, deterministic=deterministic)[0] for o in episode.observations[:-1]])

        np.testing.assert_array_equal(replay(policies[episode.snapshot]), episode.actions)
        other = policies[(episode.snapshot + 1) % 3]
        assert not np.array_equal(replay(other), episode.actions)
        assert not np.array_equal(replay(policies[episode.snapshot], deterministic=True), episode.actions)


def test_the_training_stream_holds_every_training_step(tiny_collection):
    _, result = tiny_collection
    stream = load_episodes(result.out_dir / "minari" / "mbrl_gym" / "cartpole-swingup-sac-training-v0")
    assert stream.num_steps == 200 and len(stream) == 20  # 200 training steps in 10-step episodes
    assert stream.info.metadata["kind"] == "training_stream"
    env = gym.make("mbrl_gym/cartpole-swingup-v0", control_timestep=0.05, time_limit_s=0.5)
    for episode in (stream[0], stream[19]):
        env.reset(seed=0)
        for t in range(len(episode)):
            env.unwrapped.set_state(episode.states[t])
            obs, reward, *_ = env.step(episode.actions[t])
            np.testing.assert_array_equal(obs, episode.observations[t + 1])
            assert reward == episode.infos["dense_reward"][t]  # SB3's VecEnv rounds rewards to float32
            assert reward == pytest.approx(episode.rewards[t], rel=1e-6)


class Interrupt(Exception):
    pass


class StopAt(BaseCallback):
    def __init__(self, timestep):
        super().__init__()
        self.timestep = timestep

    def _on_step(self):
        if self.num_timesteps >= self.timestep:
            raise Interrupt(f"killed at timestep {self.num_timesteps}")
        return True


def assert_same_episodes(a, b):
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        assert (x.id, x.seed, x.snapshot, x.snapshot_step) == (y.id, y.seed, y.snapshot, y.snapshot_step)
        for name in ("observations", "actions", "rewards", "terminations", "truncations"):
            np.testing.assert_array_equal(getattr(x, name), getattr(y, name), err_msg=name)
        assert x.infos.keys() == y.infos.keys()
        for key in x.infos:
            np.testing.assert_array_equal(x.infos[key], y.infos[key], err_msg=key)


def test_a_run_killed_in_training_and_in_rollouts_resumes_to_the_same_dataset(tiny_collection, tmp_path, monkeypatch):
    config, reference = tiny_collection
    out = tmp_path / "run"
    with pytest.raises(Interrupt):
        collect(config, out, progress=False, log=None, callback=StopAt(reference.snapshots[1]["timestep"] - 5))
    progress = json.loads((out / "progress.json").read_text())
    assert len(progress["snapshots"]) == 1 and not progress["dataset_path"]  # snapshot 0 was committed
    assert not list(out.rglob("*.tmp"))

    calls = {"n": 0}
    record = collect_module.record_episode

    def dies_on_the_fifth(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 5:
            raise Interrupt("killed in rollouts")
        return record(*args, **kwargs)

    monkeypatch.setattr(collect_module, "record_episode", dies_on_the_fifth)
    with pytest.raises(Interrupt):
        collect(config, out, progress=False, log=None)
    assert len(list((out / "episodes").rglob("*.npz"))) == 4
    monkeypatch.setattr(collect_module, "record_episode", record)

    resumed = collect(config, out, progress=False, log=None)
    assert [s["timestep"] for s in resumed.snapshots] == [s["timestep"] for s in reference.snapshots]
    assert [s["mean_return"] for s in resumed.snapshots] == [s["mean_return"] for s in reference.snapshots]
    assert resumed.summary == reference.summary
    assert_same_episodes(load_episodes(out), load_episodes(reference.out_dir))
    last = SAC.load(out / resumed.snapshots[-1]["path"]).policy.state_dict()
    reference_last = SAC.load(reference.out_dir / reference.snapshots[-1]["path"]).policy.state_dict()
    assert all(torch.equal(last[k], reference_last[k]) for k in last)
    assert not (out / "checkpoint" / "state_0.pkl").exists()  # only the last checkpoint is kept


class CountingCollector(Collector):
    """Records each hook call, then does what the hook does."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.calls = []

    def _train_to(self, index):
        self.calls.append(("train", index))
        return super()._train_to(index)

    def _roll_out(self, index, episodes):
        self.calls.append(("roll out", index, list(episodes)))
        super()._roll_out(index, episodes)

    def _write_datasets(self):
        self.calls.append(("write",))
        super()._write_datasets()

    def _summarise(self):
        self.calls.append(("summarise",))
        return super()._summarise()


def test_the_collector_calls_its_hooks_for_the_unfinished_work_only(tiny_collection, tmp_path):
    config, reference = tiny_collection
    out = tmp_path / "copy"
    shutil.copytree(reference.out_dir, out)
    (out / "episodes" / "snapshot_1" / "episode_0002.npz").unlink()
    collector = CountingCollector(config, out, progress=False, log=None)
    result = collector.run()
    assert collector.calls == [("roll out", 1, [2]), ("summarise",)]
    assert result.summary == reference.summary  # the episode is recorded again exactly


class StandStill:
    def predict(self, observation, state=None, episode_start=None, deterministic=False):
        return np.zeros(1, dtype=np.float32), None


class StandStillAtTheEnd(Collector):
    """Rolls the last snapshot out with a policy that does nothing."""

    def _policy(self, index):
        return StandStill() if index == len(self.plan.snapshot_steps) - 1 else super()._policy(index)


def test_a_collector_subclass_changes_the_rollout_policy_through_its_hook(tiny_collection, tmp_path):
    config, reference = tiny_collection
    out = tmp_path / "still"
    shutil.copytree(reference.out_dir, out)
    shutil.rmtree(out / "episodes" / "snapshot_2")
    progress = json.loads((out / "progress.json").read_text())
    (out / "progress.json").write_text(json.dumps({**progress, "dataset_path": None}))  # killed before the dataset
    StandStillAtTheEnd(config, out, progress=False, log=None).run()
    data, original = load_episodes(out), load_episodes(reference.out_dir)
    assert all(not episode.actions.any() for episode in data.filter(snapshots=2))
    assert original.filter(snapshots=2)[0].actions.any()
    assert_same_episodes(data.filter(snapshots=[0, 1]), original.filter(snapshots=[0, 1]))


def test_a_rerun_with_another_config_is_refused_by_field(tiny_collection):
    config, result = tiny_collection
    with pytest.raises(ValueError, match=r"another config \(seed: 3 -> 4\)"):
        collect(config.replace(seed=4), result.out_dir, progress=False, log=None)


def test_a_refused_config_leaves_no_trace_in_the_folder(tmp_path):
    with pytest.raises(ValueError, match="do not fit"):
        collect(tiny_config(total_timesteps=25), tmp_path, progress=False, log=None)
    assert not (tmp_path / "config.json").exists() and not (tmp_path / ".lock").exists()


@pytest.mark.parametrize(
    "changes, message",
    [
        (dict(task="cartpole-swingupp"), "unknown task 'cartpole-swingupp'.*did you mean cartpole-swingup"),
        (dict(algo="dqn"), "unknown algorithm 'dqn'"),
        (dict(n_snapshots=0), "n_snapshots must be a positive integer"),
        (dict(snapshot_steps=(10, 20)), "snapshot_steps lists 2 timesteps but n_snapshots is 3"),
        (dict(dataset_id="mine"), "must end in -v<N>"),
        (dict(reward="sparse"), "reward must be"),
    ],
)
def test_bad_configs_are_refused_by_name(changes, message):
    with pytest.raises(ValueError, match=message):
        tiny_config(**changes)


@pytest.mark.parametrize(
    "changes, message",
    [
        (dict(total_timesteps=25), r"3 snapshots do not fit in 20 training timesteps.*every one training episode"),
        (dict(total_timesteps=5), "shorter than one training episode"),
        (dict(snapshot_steps=(10, 25, 40), total_timesteps=40), r"\[25\] do not fall on a training boundary"),
        (dict(algo="ppo", total_timesteps=100, hyperparams={}), "shorter than one rollout"),
        (dict(control_dt=0.033), "not a whole multiple"),
        (dict(hyperparams={"learning_rat": 1e-3}), r"SAC has no hyperparameter\(s\) \['learning_rat'\]"),
    ],
)
def test_snapshots_that_do_not_fit_the_timesteps_are_refused(changes, message):
    with pytest.raises(ValueError, match=message):
        plan_collection(tiny_config(**changes))


@pytest.mark.parametrize("algo, hyperparams", [("td3", {"learning_starts": 10}), ("ppo", {"n_steps": 20}), ("tqc", {})])
def test_td3_ppo_and_tqc_collect_too(algo, hyperparams, tmp_path, monkeypatch):
    hyperparams = {**hyperparams, "batch_size": 10, "policy_kwargs": {"net_arch": [8]}}
    config = CollectConfig(
        task="cartpole-swingup",
        algo=algo,
        total_timesteps=40,
        n_snapshots=2,
        episodes_per_snapshot=2,
        control_dt=0.05,
        time_limit_s=0.5,
        hyperparams=hyperparams,
    )
    monkeypatch.chdir(tmp_path)
    result = collect(config, "out", progress=False, log=None)  # a relative folder, as the CLI gets it
    data = load_episodes("out")
    assert result.dataset_id == f"mbrl_gym/cartpole-swingup-{algo}-v0"
    assert len(data) == 4 and data.snapshots == [0, 1] and data.info.metadata["algo"] == algo
    if algo == "td3":  # a deterministic actor explores with the configured Gaussian noise in rollouts too
        assert "NormalActionNoise" in data.info.metadata["hyperparameters"]["action_noise"]


def _torchrl_replay(result, tmp_path, monkeypatch):
    from torchrl.data.datasets.minari_data import MinariExperienceReplay

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(result.out_dir / "minari"))
    return MinariExperienceReplay(
        "mbrl_gym/cartpole-swingup-sac-v0", batch_size=8, root=tmp_path / "torchrl", load_from_local_minari=True
    )


def _leaves(td):
    return {k: (tuple(v.shape), v.dtype) for k, v in td.items(include_nested=True, leaves_only=True)}


def test_torchrl_reads_the_dataset_and_our_adapter_matches_its_layout_with_the_data(
    tiny_collection, tmp_path, monkeypatch
):
    from mbrl_gym.data.torchrl_io import replay_buffer, to_tensordict

    _, result = tiny_collection
    replay = _torchrl_replay(result, tmp_path, monkeypatch)
    data = load_episodes(result.out_dir)
    theirs, ours = replay[:], to_tensordict(data)
    assert len(theirs) == 90 and _leaves(ours) == _leaves(theirs)
    first = data[0]
    np.testing.assert_array_equal(ours["observation"][:10].numpy(), first.observations[:-1])
    np.testing.assert_array_equal(ours["next", "observation"][:10].numpy(), first.observations[1:])
    np.testing.assert_array_equal(ours["info", "state"][:10].numpy(), first.states[:-1])
    np.testing.assert_array_equal(ours["next", "info", "dense_reward"][:10].numpy(), first.infos["dense_reward"])
    assert ours["next", "truncated"][:10, 0].tolist() == [False] * 9 + [True]
    assert ours["episode"][-1] == 8
    batch = replay_buffer(data, batch_size=8).sample()
    assert batch.batch_size[0] == 8 and batch["next", "observation"].shape == (8, 5)


@pytest.mark.xfail(strict=True, reason="torchrl 0.14.1 memmap_like()s the filled data away: all zeros")
def test_torchrl_minari_experience_replay_returns_the_data(tiny_collection, tmp_path, monkeypatch):
    _, result = tiny_collection
    storage = _torchrl_replay(result, tmp_path, monkeypatch)[:]
    first = load_episodes(result.out_dir)[0]
    np.testing.assert_array_equal(storage["observation"][:10].numpy(), first.observations[:-1])


def test_the_cli_resumes_a_finished_collection_and_prints_its_summary(tiny_collection, tmp_path, capsys):
    _, result = tiny_collection
    out = tmp_path / "copy"
    shutil.copytree(result.out_dir, out)
    args = [
        "collect",
        "--task",
        TINY["task"],
        "--timesteps",
        str(TINY["total_timesteps"]),
        "--snapshots",
        str(TINY["n_snapshots"]),
        "--episodes-per-snapshot",
        str(TINY["episodes_per_snapshot"]),
        "--control-dt",
        "0.05",
        "--time-limit-s",
        "0.5",
        "--seed",
        "3",
        "--hyperparams",
        json.dumps(TINY["hyperparams"]),
        "--log-transitions",
        "--no-progress",
        "--threads",
        "1",
        "--out",
        str(out),
    ]
    assert main(args) == 0
    printed = capsys.readouterr().out
    assert "normalised score of 3 episodes each" in printed and "mbrl_gym/cartpole-swingup-sac-v0" in printed
    assert main([*args[:-2], "--seed", "4", "--out", str(out)]) == 2
    assert "another config (seed: 3 -> 4)" in capsys.readouterr().err
    assert main(["collect", "--task", "walker-walkk", "--out", str(tmp_path / "x")]) == 2
    assert "unknown task 'walker-walkk'" in capsys.readouterr().err


@pytest.mark.slow
@pytest.mark.parametrize("collection", ["tiny_collection", "repeated_collection"])
def test_a_collect_process_killed_with_sigkill_resumes_to_the_same_dataset(collection, tmp_path, request):
    import os
    import signal
    import subprocess
    import sys
    import time

    config, reference = request.getfixturevalue(collection)
    out = tmp_path / "killed"
    args = [sys.executable, "-m", "mbrl_gym.cli", "collect", "--task", config.task, "--out", str(out), "--no-progress"]
    args += ["--timesteps", "200", "--snapshots", "3", "--episodes-per-snapshot", "3", "--seed", "3"]
    args += ["--control-dt", "0.05", "--time-limit-s", "0.5", "--log-transitions"]
    args += ["--hyperparams", json.dumps(config.hyperparams), "--action-repeat", str(config.action_repeat)]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    process = subprocess.Popen(args, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    # Generous: a loaded machine (parallel tests, background jobs) starts Python and torch slowly.
    deadline = time.monotonic() + 300
    progress = out / "progress.json"
    # Kill it as soon as the first snapshot is committed, wherever it is then.
    committed = False
    while time.monotonic() < deadline and process.poll() is None:
        if progress.exists() and json.loads(progress.read_text())["snapshots"]:
            committed = True
            break
        time.sleep(0.02)
    process.send_signal(signal.SIGKILL)
    assert committed, f"the collection never committed a snapshot: {process.stderr.read().decode()[-2000:]}"
    process.wait(timeout=30)
    assert process.returncode == -signal.SIGKILL, process.stderr.read().decode()[-2000:]
    assert (out / ".lock").exists()  # a killed run leaves its lock behind
    assert not json.loads(progress.read_text())["dataset_path"]

    resumed = collect(config, out, progress=False, log=None)  # takes over the dead process's lock
    assert resumed.summary == reference.summary
    assert_same_episodes(load_episodes(out), load_episodes(reference.out_dir))


def test_a_corrupt_snapshot_met_on_resume_is_named_with_what_to_do(tiny_collection, tmp_path):
    _, result = tiny_collection
    out = tmp_path / "copy"
    shutil.copytree(result.out_dir, out)
    (out / "episodes" / "snapshot_0" / "episode_0000.npz").unlink()  # a rollout to redo from snapshot 0
    snapshot = out / "snapshots" / "snapshot_0.zip"
    snapshot.write_bytes(snapshot.read_bytes()[:300])
    with pytest.raises(
        ValueError, match=r"snapshot_0\.zip is corrupt \(.*\); delete .*copy to start the collection over"
    ):
        collect(tiny_config(), out, progress=False, log=None)
    snapshot.unlink()
    with pytest.raises(ValueError, match=r"snapshot_0\.zip is missing; delete"):
        collect(tiny_config(), out, progress=False, log=None)


def test_a_refused_collection_leaves_no_folder_and_a_file_is_no_folder(tmp_path):
    with pytest.raises(ValueError, match="shorter than one training episode"):
        collect(tiny_config(total_timesteps=5), tmp_path / "run", progress=False, log=None)
    assert not (tmp_path / "run").exists()
    (tmp_path / "file").write_text("mine")
    with pytest.raises(ValueError, match="collection folder .*file' is a file, not a folder"):
        collect(tiny_config(), tmp_path / "file", progress=False, log=None)
    assert (tmp_path / "file").read_text() == "mine"


def test_the_agent_device_is_resolved_before_the_folder_is_made(tmp_path, monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert plan_collection(tiny_config(device="auto")).device == "cpu"
    with pytest.raises(ValueError, match=r"CollectConfig.device='cuda': no CUDA device is available"):
        collect(tiny_config(device="cuda"), tmp_path / "run", progress=False, log=None)
    assert not (tmp_path / "run").exists()


def test_summary_plot_draws_a_mean_outside_its_percentile_range(tmp_path):
    # 17 episodes at 980 and 3 at 0: p20 = 980 > mean = 833 (a ball_in_cup snapshot looked like this).
    from mbrl_gym.common.stats import percentiles
    from mbrl_gym.data.summary import plot_summary

    scores = percentiles([980.0] * 17 + [0.0] * 3)
    assert scores["mean"] < scores["p20"]
    summary = [{"snapshot": 0, "timestep": 100, "episodes": 20, "score": scores, "task_score": scores}]
    plot_summary(summary, tmp_path / "summary.png", "skewed")
    assert (tmp_path / "summary.png").stat().st_size > 0


class NoTraining(Collector):
    def _train_to(self, index):
        raise AssertionError(f"trained snapshot {index}: it should have been taken from the source")


def test_a_collection_rolls_out_another_ones_snapshots_with_correlated_noise_and_never_trains(
    tiny_collection, tmp_path, monkeypatch
):
    config, source = tiny_collection
    noisy = config.replace(
        log_transitions=False, rollout_noise_std=0.5, rollout_noise_correlation_s=0.1, episodes_per_snapshot=2
    )
    result = NoTraining(noisy, tmp_path / "noisy", progress=False, log=None, snapshots_from=source.out_dir).run()
    for snapshot in source.snapshots:
        assert (result.out_dir / snapshot["path"]).read_bytes() == (source.out_dir / snapshot["path"]).read_bytes()
    progress = json.loads((result.out_dir / "progress.json").read_text())
    assert progress["snapshots_from"] == str(source.out_dir)
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(result.out_dir / "minari"))
    meta = minari.load_dataset("mbrl_gym/cartpole-swingup-sac-v0").storage.metadata["mbrl_gym"]
    assert meta["rollout_noise"] == {"std": 0.5, "correlation_s": 0.1}
    assert meta["snapshots_from"] == str(source.out_dir) and meta["snapshots"] == source.snapshots
    data, original = load_episodes(result.out_dir), load_episodes(source.out_dir)
    assert len(data) == 6
    policies = [SAC.load(source.out_dir / s["path"]) for s in source.snapshots]
    carry = np.exp(-0.05 / 0.1)
    for episode in data:
        i, j = episode.snapshot, episode.id % 2
        mine = original.filter(snapshots=i)[j]
        np.testing.assert_array_equal(episode.observations[0], mine.observations[0])  # the same reset seeds
        # Each action is the snapshot's own sample at that observation plus the AR(1) noise, clipped.
        torch.manual_seed(derive_seed(3, 2, i, j))
        rng, noise = np.random.default_rng(derive_seed(3, 2, i, j)), None
        for t, observation in enumerate(episode.observations[:-1]):
            own = policies[i].predict(observation)[0]
            noise = CorrelatedNoise(0.5, 0.1).step(rng, noise, own.shape, carry)
            np.testing.assert_array_equal(episode.actions[t], np.clip(own + noise, -1, 1).astype(np.float32))
        assert not np.array_equal(episode.actions, mine.actions)


def test_taking_snapshots_is_refused_where_the_training_differs_or_the_source_is_unfinished(tiny_collection, tmp_path):
    config, source = tiny_collection
    plain = config.replace(log_transitions=False)
    with pytest.raises(ValueError, match=r"trained its agent with another config \(seed: 3 -> 4\); only the rollouts'"):
        collect(plain.replace(seed=4), tmp_path / "a", progress=False, log=None, snapshots_from=source.out_dir)
    with pytest.raises(ValueError, match="log_transitions records the agent's training"):
        collect(config, tmp_path / "b", progress=False, log=None, snapshots_from=source.out_dir)
    with pytest.raises(ValueError, match="holds no collection"):
        collect(plain, tmp_path / "c", progress=False, log=None, snapshots_from=tmp_path)
    unfinished = tmp_path / "unfinished"
    shutil.copytree(source.out_dir, unfinished)
    progress = json.loads((unfinished / "progress.json").read_text())
    (unfinished / "progress.json").write_text(json.dumps({**progress, "snapshots": progress["snapshots"][:1]}))
    with pytest.raises(ValueError, match="has trained 1 of its 3 snapshots; finish it first"):
        collect(plain, tmp_path / "d", progress=False, log=None, snapshots_from=unfinished)


def test_a_folder_written_before_the_rollout_noise_existed_still_resumes(tiny_collection, tmp_path):
    config, source = tiny_collection
    out = tmp_path / "old"
    shutil.copytree(source.out_dir, out)
    recorded = json.loads((out / "config.json").read_text())
    old = {k: v for k, v in recorded.items() if not k.startswith("rollout_noise")}
    assert old != recorded
    (out / "config.json").write_text(json.dumps(old))
    assert collect(config, out, progress=False, log=None).summary == source.summary
    with pytest.raises(ValueError, match=r"another config \(rollout_noise_std: 0.0 -> 0.2\)"):
        collect(config.replace(rollout_noise_std=0.2), out, progress=False, log=None)


def test_the_cli_rolls_out_a_finished_collections_snapshots_with_noise(tiny_collection, tmp_path, capsys):
    _, source = tiny_collection
    common = ["collect", "--task", TINY["task"], "--timesteps", str(TINY["total_timesteps"])]
    common += ["--snapshots", "3", "--episodes-per-snapshot", "2", "--control-dt", "0.05", "--time-limit-s", "0.5"]
    common += ["--seed", "3", "--hyperparams", json.dumps(TINY["hyperparams"]), "--no-progress", "--threads", "1"]
    noise = ["--rollout-noise-std", "0.4", "--rollout-noise-correlation-s", "0.2"]
    out = tmp_path / "noisy"
    assert main([*common, *noise, "--snapshots-from", str(source.out_dir), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert f"took the 3 trained snapshots of {source.out_dir}" in printed
    assert f"snapshots from {source.out_dir}, trained there in" in printed
    recorded = json.loads((out / "config.json").read_text())
    assert recorded["rollout_noise_std"] == 0.4 and recorded["rollout_noise_correlation_s"] == 0.2
    assert main([*common, "--rollout-noise-std", "-1", "--out", str(tmp_path / "bad")]) == 2
    assert "rollout_noise_std must be a finite number >= 0, got -1.0" in capsys.readouterr().err
