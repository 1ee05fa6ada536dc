"""The one subsampling and windowing rule: the loader's WindowSet, the trainer's Trajectories and
sampler, and the metrics all take the same model steps and the same window starts."""

import numpy as np
import pytest
import torch

from mbrl_gym.data.episode import Episode
from mbrl_gym.data.windows import WindowSet, model_actions, subsample_indices, window_starts
from mbrl_gym.models.data import Trajectories, WindowSampler


def episodes(lengths=(13, 7, 2, 20), seed=0):
    rng = np.random.default_rng(seed)
    return [
        Episode(
            rng.normal(size=(t + 1, 3)).astype(np.float32),
            rng.normal(size=(t, 2)).astype(np.float32),
            rng.normal(size=t),
            np.zeros(t, bool),
            np.zeros(t, bool),
            id=i,
        )
        for i, t in enumerate(lengths)
    ]


def test_subsample_indices_drop_the_remainder_and_block_the_actions():
    rows, blocks = subsample_indices(7, 3)
    assert rows.tolist() == [0, 3, 6] and blocks.tolist() == [[0, 1, 2], [3, 4, 5]]
    rows, blocks = subsample_indices(2, 3)
    assert rows.tolist() == [0] and blocks.shape == (0, 3)
    with pytest.raises(ValueError, match="subsampling factor must be >= 1"):
        subsample_indices(5, 0)


def test_window_starts_episode_by_episode():
    starts = window_starts([4, 1, 3], horizon=2, stride=1)
    assert starts.tolist() == [[0, 0], [0, 1], [0, 2], [2, 0], [2, 1]]
    assert window_starts([7], horizon=2, stride=3).tolist() == [[0, 0], [0, 3]]
    assert window_starts([1], horizon=2).shape == (0, 2)


@pytest.mark.parametrize("k", [1, 2, 3])
def test_the_loader_and_the_trainer_take_the_same_model_steps(k):
    data = episodes()
    windows = WindowSet(data, horizon=2, subsample=k).all()
    trajectories = Trajectories([e.observations for e in data], [e.actions for e in data], 0.01).subsample(k)
    # The model's action per model step is the mean of the loader's block, in both views.
    expected = trajectories.window_starts(2)
    assert len(expected) == len(windows)
    kept = [i for i, e in enumerate(data) if len(e) // k > 0]  # Trajectories.subsample drops the others
    assert len(trajectories.observations) == len(kept)
    for row, (position, start) in enumerate(expected):
        source = kept[position]
        assert windows.episode_ids[row] == data[source].id and windows.starts[row] == start
        np.testing.assert_array_equal(windows.observations[row], trajectories.observations[position][start : start + 3])
        np.testing.assert_array_equal(windows.model_actions[row], trajectories.actions[position][start : start + 2])
    np.testing.assert_array_equal(model_actions(windows.actions), windows.actions.mean(axis=-2))
    # The trainer's sampler draws from exactly those windows.
    sampler = WindowSampler(trajectories, 2, torch.device("cpu"))
    assert len(sampler) == len(expected)
    obs, act = sampler.sample(1, len(sampler) * 4, 2, torch.Generator().manual_seed(0))
    drawn = {tuple(o.flatten().tolist()) for o in obs[0]}
    assert drawn <= {tuple(o.flatten().tolist()) for o in torch.from_numpy(windows.observations)}
