import numpy as np
import pytest

from mbrl_gym.models import Trajectories


def numbered(lengths):
    """Episodes whose observation rows carry (episode, step) and whose actions carry the step."""
    obs = [np.stack([np.full(n + 1, i), np.arange(n + 1)], axis=1).astype(np.float32) for i, n in enumerate(lengths)]
    act = [np.arange(n, dtype=np.float32)[:, None] for n in lengths]
    return Trajectories(obs, act, 0.01)


def segments(part):
    return [(int(o[0, 0]), int(o[0, 1]), len(o) - 1) for o in part.observations]


def test_holdout_blocks_partition_every_step_into_train_and_test():
    train, test = numbered([23, 10, 7]).holdout_blocks(block_steps=5, every=3)
    # Episode i holds out its blocks b with (b + i) % 3 == 0: episode 0 blocks 0 and 3 (steps 0-4, 15-19),
    # episode 1 none of its two, episode 2 block 1 (steps 5-6, the short last block).
    assert segments(test) == [(0, 0, 5), (0, 15, 5), (2, 5, 2)]
    assert segments(train) == [(0, 5, 10), (0, 20, 3), (1, 0, 10), (2, 0, 5)]
    for part in (train, test):
        for o, a in zip(part.observations, part.actions, strict=True):
            np.testing.assert_array_equal(o[:-1, 1], a[:, 0])  # observations and actions stay aligned
            assert o[-1, 1] == o[0, 1] + len(a)  # a segment ends on the observation after its last step
    assert train.n_transitions + test.n_transitions == 23 + 10 + 7


def test_holdout_blocks_refuses_what_leaves_no_test_or_no_training_data():
    with pytest.raises(ValueError, match="too short to hold out blocks"):
        numbered([4]).holdout_blocks(block_steps=5, every=3)  # one block, held out
    with pytest.raises(ValueError, match="every >= 2"):
        numbered([20]).holdout_blocks(block_steps=5, every=1)
