import numpy as np
import pytest
import torch

from mbrl_gym.models import MixedWindowSampler, Trajectories, WindowSampler, mixed_training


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


def test_holdout_blocks_from_a_first_phase_split_a_tail_of_episodes_as_the_whole_split_does():
    data = numbered([23, 10, 7, 12])
    train, test = data.holdout_blocks(block_steps=5, every=3)
    tail = Trajectories(data.observations[2:], data.actions[2:], data.dt)
    tail_train, tail_test = tail.holdout_blocks(block_steps=5, every=3, first_phase=2)
    assert segments(tail_train) == [s for s in segments(train) if s[0] >= 2]
    assert segments(tail_test) == [s for s in segments(test) if s[0] >= 2]
    assert segments(tail.holdout_blocks(5, 3)[1]) != segments(tail_test)  # without the phase, other blocks


def constant(value, n_episodes=2, steps=20):
    obs = [np.full((steps + 1, 3), value, np.float32) for _ in range(n_episodes)]
    act = [np.full((steps, 1), value, np.float32) for _ in range(n_episodes)]
    return WindowSampler(Trajectories(obs, act, 0.01), length=4, device=torch.device("cpu"))


def test_mixed_windows_give_each_source_its_share_of_every_batch():
    sampler = MixedWindowSampler([constant(0.0), constant(1.0)], [0.25, 0.75])
    # 10 x 0.25 = 2.5 and 7.5: the half left over goes to the first source (the tie's earlier).
    assert sampler.counts(10) == [3, 7] and sampler.counts(8) == [2, 6] and sampler.counts(1) == [0, 1]
    generator = torch.Generator().manual_seed(0)
    obs, act = sampler.sample(n_members=3, batch=10, horizon=4, generator=generator)
    assert obs.shape == (3, 10, 5, 3) and act.shape == (3, 10, 4, 1)
    from_second = obs[..., 0, 0] == 1.0
    assert from_second.sum(dim=1).tolist() == [7, 7, 7]  # every member gets the split
    assert torch.equal(act[..., 0, 0] == 1.0, from_second)  # actions come from the same source as observations
    obs, _ = sampler.sample(n_members=2, batch=1, horizon=2, generator=generator)
    assert obs.shape == (2, 1, 3, 3) and (obs == 1).all()  # a source with no share in this batch is not drawn


@pytest.mark.parametrize("fractions", [[0.5], [0.5, 0.6], [1.0, 0.0], [float("nan"), 1.0], [-0.5, 1.5]])
def test_mixed_windows_refuse_fractions_that_are_not_a_split(fractions):
    sources = [constant(0.0), constant(1.0)]
    with pytest.raises(ValueError, match="fraction"):
        MixedWindowSampler(sources, fractions)


def test_mixed_training_weights_the_validation_like_the_batch_over_the_groups_that_hold_data_out():
    def filled(value, n_episodes, steps=8):
        obs = [np.full((steps + 1, 1), value, np.float32) for _ in range(n_episodes)]
        return Trajectories(obs, [np.zeros((steps, 1), np.float32) for _ in range(n_episodes)], 0.01)

    first, second, third = filled(0.0, 3), filled(1.0, 1), filled(2.0, 2)
    sampler, tests = mixed_training(
        [(first, first, 0.5), (second, None, 0.3), (third, third, 0.2)], horizon=2, device=torch.device("cpu")
    )
    assert sampler.counts(10) == [5, 3, 2]
    assert [test for test, _ in tests] == [first, third]  # the group without a held-out part is trained on only
    assert [share for _, share in tests] == pytest.approx([0.5 / 0.7, 0.2 / 0.7])
    # At a model step of two data steps every group is drawn at that step: an 8-step episode is 4 model steps,
    # 3 windows of 2.
    coarse, _ = mixed_training(
        [(first, first, 0.5), (third, third, 0.5)], horizon=2, device=torch.device("cpu"), substeps=2
    )
    assert [len(source) for source in coarse.sources] == [3 * 3, 2 * 3]
    with pytest.raises(ValueError, match="no group holds data out"):
        mixed_training([(first, None, 0.5), (third, None, 0.5)], horizon=2, device=torch.device("cpu"))
