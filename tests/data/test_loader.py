"""The loader: seeded split by episode, windows and subsampling against the stored episodes, any Box dataset, errors."""

import json
import shutil

import gymnasium as gym
import numpy as np
import pytest

from mbrl_gym.data import Episode, load_episodes, split_episodes, write_dataset
from mbrl_gym.data.minari_io import minari_root

STEPS = 10


@pytest.fixture(scope="module")
def data(tiny_collection):
    return load_episodes(tiny_collection[1].out_dir)


def test_the_stored_split_is_seeded_disjoint_by_episode_and_stratified_by_snapshot(data, tiny_collection):
    config, _ = tiny_collection
    train, test = data.split()
    train_ids, test_ids = set(train.episode_ids), set(test.episode_ids)
    assert not train_ids & test_ids and train_ids | test_ids == set(range(9))
    for snapshot in range(3):  # 3 episodes per snapshot: one goes to test (20% rounded, at least one)
        assert sum(e.snapshot == snapshot for e in test) == 1
    # It is the documented function of (ids, snapshots, fraction, the collection's seed).
    assert (sorted(train_ids), sorted(test_ids)) == split_episodes(range(9), [i // 3 for i in range(9)], 0.2, 3)
    assert data.info.metadata["split"]["seed"] == config.seed
    # Filtering keeps each episode's side.
    only_last = data.filter(snapshots=[2])
    last_train, last_test = only_last.split()
    assert set(last_train.episode_ids) == {i for i in train_ids if i >= 6}
    assert set(last_test.episode_ids) == {i for i in test_ids if i >= 6}


def test_computed_splits_are_stable_commute_with_filters_and_follow_the_seed():
    ids, groups = list(range(100)), [i // 20 for i in range(100)]
    train, test = split_episodes(ids, groups, 0.2, seed=7)
    assert (train, test) == split_episodes(ids, groups, 0.2, seed=7)
    assert len(test) == 20 and all(sum(1 for i in test if i // 20 == g) == 4 for g in range(5))
    # The split of one group does not depend on the others.
    _, test_g2 = split_episodes(ids[40:60], groups[40:60], 0.2, seed=7)
    assert test_g2 == [i for i in test if 40 <= i < 60]
    assert split_episodes(ids, groups, 0.2, seed=8)[1] != test
    with pytest.raises(ValueError, match="test_fraction"):
        split_episodes(ids, None, 1.0)


@pytest.mark.parametrize("horizon, subsample", [(1, 1), (4, 1), (2, 3), (1, 5)])
def test_windows_are_slices_of_the_stored_episodes(data, horizon, subsample):
    windows = data.windows(horizon, subsample=subsample)
    per_episode = STEPS // subsample - horizon + 1
    assert len(windows) == len(data) * per_episode
    batch = windows.sample(32, rng=0)
    assert batch.observations.shape == (32, horizon + 1, 5)
    assert batch.actions.shape == (32, horizon, subsample, 1)
    assert batch.states.shape == (32, horizon + 1, 7)
    by_id = {e.id: e for e in data}
    for b in range(32):
        episode, s, k = by_id[batch.episode_ids[b]], batch.starts[b], subsample
        steps = np.arange(s * k, (s + horizon) * k)
        np.testing.assert_array_equal(batch.observations[b], episode.observations[s * k : (s + horizon) * k + 1 : k])
        np.testing.assert_array_equal(batch.actions[b], episode.actions[steps].reshape(horizon, k, 1))
        np.testing.assert_array_equal(batch.rewards[b], episode.rewards[steps].reshape(horizon, k))
        np.testing.assert_array_equal(batch.states[b], episode.states[s * k : (s + horizon) * k + 1 : k])
        np.testing.assert_array_equal(batch.infos["task_reward"][b], episode.infos["task_reward"][steps].reshape(-1, k))
        np.testing.assert_array_equal(batch.truncations[b], episode.truncations[steps[k - 1 :: k]])
        assert batch.snapshots[b] == episode.snapshot
    assert data.model_dt(subsample) == pytest.approx(0.05 * subsample)


def test_transitions_cover_every_model_step(data):
    tr = data.transitions(subsample=2)
    assert len(tr) == len(data) * STEPS // 2 and tr.actions.shape == (len(tr), 2, 1)
    first = data[0]
    np.testing.assert_array_equal(tr.observations[:5], first.observations[0:10:2])
    np.testing.assert_array_equal(tr.next_observations[:5], first.observations[2:11:2])
    np.testing.assert_array_equal(tr.next_states[:5], first.states[2:11:2])
    assert tr.truncations[:5].tolist() == [False] * 4 + [True]
    torch_batch = data.windows(2).get([0, 1]).to_torch()
    assert (
        torch_batch["observations"].shape == (2, 3, 5) and str(torch_batch["obs_infos/state"].dtype) == "torch.float32"
    )


def test_windows_longer_than_any_episode_are_refused(data):
    with pytest.raises(ValueError, match="no window of 4 model steps fits: the longest episode has 3 model steps"):
        data.windows(4, subsample=3)
    with pytest.raises(ValueError, match="horizon must be a positive integer"):
        data.windows(0)


def test_filter_by_snapshot(data):
    last = data.filter(snapshots=2)
    assert len(last) == 3 and last.snapshots == [2] and last.episode_ids == [6, 7, 8]
    assert load_episodes(data.info.path, snapshots=[0, 1]).episode_ids == list(range(6))
    with pytest.raises(ValueError, match=r"snapshots \[7\] are not in .* it has \[0, 1, 2\]"):
        data.filter(snapshots=[7])


def test_data_of_another_task_or_size_is_refused_by_name(data):
    walker = gym.make("mbrl_gym/walker-walk-v0")
    with pytest.raises(ValueError, match="holds cartpole-swingup episodes; env mbrl_gym/walker-walk-v0 is walker-walk"):
        data.check_compatible(walker)
    with pytest.raises(ValueError, match="observations of size 5; the given task expects size 24"):
        data.check_compatible(obs_dim=24)
    with pytest.raises(ValueError, match="actions of size 1"):
        data.check_compatible(action_dim=2)
    with pytest.raises(ValueError, match="holds cartpole-swingup episodes; task finger-spin"):
        data.check_compatible("finger-spin")
    with pytest.raises(ValueError, match="not a whole multiple of dataset .* control step 0.05 s"):
        data.check_compatible(control_dt=0.075)
    data.check_compatible(gym.make("mbrl_gym/cartpole-swingup-v0", control_timestep=0.1))  # a coarser model step
    # An explicit step is checked, never replaced by the env's own (0.05 s here, which would pass).
    env = gym.make("mbrl_gym/cartpole-swingup-v0", control_timestep=0.05)
    for bad in (0, 0.0, float("nan")):
        with pytest.raises(ValueError, match="control_dt must be a positive number of seconds"):
            data.check_compatible(env, control_dt=bad)
    with pytest.raises(ValueError, match="holds cartpole-swingup episodes"):
        load_episodes(data.info.path, task="walker-walk")


def _random_episodes(env, n, steps, seed=0):
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        obs = rng.normal(size=(steps + 1, *env.observation_space.shape)).astype(env.observation_space.dtype)
        actions = np.stack([env.action_space.sample() for _ in range(steps)])
        done = np.zeros(steps, bool)
        out.append(Episode(obs, actions, rng.normal(size=steps), done, np.r_[done[:-1], True]))
    return out


def test_any_minari_dataset_with_box_spaces_loads(tmp_path):
    env = gym.make("Pendulum-v1")
    write_dataset("other/pendulum-random-v0", [_random_episodes(env, 5, 12)], env, tmp_path, {})
    data = load_episodes(tmp_path / "other" / "pendulum-random-v0")
    assert len(data) == 5 and data.info.task is None and data.snapshots == [] and data.info.obs_dim == 3
    train, test = data.split()
    assert len(train) == 4 and len(test) == 1
    assert data.windows(3).all().observations.shape == (5 * 10, 4, 3)
    with pytest.raises(ValueError, match="records no snapshots"):
        data.filter(snapshots=[0])
    with minari_root(tmp_path):
        assert load_episodes("other/pendulum-random-v0").episode_ids == list(range(5))  # by id


def test_datasets_with_other_spaces_are_refused_by_name(tmp_path):
    env = gym.make("CartPole-v1")
    write_dataset("other/cartpole-discrete-v0", [_random_episodes(env, 2, 5)], env, tmp_path, {})
    with pytest.raises(ValueError, match="reads Box spaces only; its action space is Discrete"):
        load_episodes(tmp_path / "other" / "cartpole-discrete-v0")


def test_empty_corrupt_and_missing_datasets_get_clear_errors(data, tmp_path):
    source = data.info.path
    broken = tmp_path / "broken"
    shutil.copytree(source, broken)
    main = broken / "data" / "main_data.hdf5"
    main.write_bytes(b"")
    with pytest.raises(ValueError, match=r"main_data.hdf5 is empty \(0 bytes\)"):
        load_episodes(broken)
    main.write_bytes(b"this is not an HDF5 file" * 10)
    with pytest.raises(ValueError, match="main_data.hdf5 is corrupt"):
        load_episodes(broken)
    (broken / "data" / "metadata.json").write_text("{not json")
    with pytest.raises(ValueError, match="metadata.json is corrupt"):
        load_episodes(broken)
    with pytest.raises(FileNotFoundError, match="no dataset 'mbrl_gym/nothing-v0'"):
        load_episodes("mbrl_gym/nothing-v0")
    (tmp_path / "empty_dir").mkdir()
    with pytest.raises(ValueError, match="holds no Minari dataset"):
        load_episodes(tmp_path / "empty_dir")
    unfinished = tmp_path / "unfinished"
    unfinished.mkdir()
    (unfinished / "progress.json").write_text(json.dumps({"snapshots": [], "dataset_path": None}))
    with pytest.raises(ValueError, match="has not finished writing its dataset"):
        load_episodes(unfinished)


def test_a_dataset_without_episodes_is_refused(tmp_path):
    env = gym.make("Pendulum-v1")
    write_dataset("other/pendulum-one-v0", [_random_episodes(env, 1, 4)], env, tmp_path, {})
    path = tmp_path / "other" / "pendulum-one-v0"
    meta = json.loads((path / "data" / "metadata.json").read_text())
    meta["total_episodes"] = 0
    (path / "data" / "metadata.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match="holds no episodes"):
        load_episodes(path)
