import torch

from mbrl_gym.planning.noise import colored_noise


def lag1_correlation(x):
    return float((x[:, 1:] * x[:, :-1]).mean() / x.var())


def test_noise_has_unit_variance_and_colour_sets_correlation():
    gen = torch.Generator().manual_seed(0)
    white = colored_noise(0.0, 4000, 25, 2, gen)
    pink = colored_noise(1.0, 4000, 25, 2, gen)
    red = colored_noise(3.0, 4000, 25, 2, gen)
    for x in (white, pink, red):
        assert x.shape == (4000, 25, 2) and x.dtype == torch.float32
        assert abs(float(x.var()) - 1.0) < 0.05
    assert abs(lag1_correlation(white)) < 0.05
    assert 0.2 < lag1_correlation(pink) < lag1_correlation(red)
    assert lag1_correlation(red) > 0.85


def test_noise_is_reproducible_from_the_generator_and_handles_odd_lengths():
    a = colored_noise(2.0, 5, 19, 3, torch.Generator().manual_seed(7))
    b = colored_noise(2.0, 5, 19, 3, torch.Generator().manual_seed(7))
    torch.testing.assert_close(a, b)
    assert colored_noise(2.0, 3, 1, 1).shape == (3, 1, 1)
