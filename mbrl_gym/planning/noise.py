"""Colored (1/f^beta) Gaussian noise along time, as in iCEM; beta = 0 is white noise."""

from __future__ import annotations

import torch


def colored_noise(
    beta: float, n_samples: int, n_points: int, n_dims: int, generator: torch.Generator | None = None
) -> torch.Tensor:
    """Noise ``[n_samples, n_points, n_dims]`` with unit variance per entry and power ~ 1/f^beta along time.

    Each (sample, dim) series is drawn in the frequency domain with amplitudes f^(-beta/2) (the
    lowest frequency stands in for f = 0) and transformed back; larger beta gives smoother,
    more correlated series. The scale is normalised analytically so every entry has variance 1.
    """
    if n_points < 1:
        raise ValueError(f"n_points must be >= 1, got {n_points}")
    freqs = torch.fft.rfftfreq(n_points, dtype=torch.float64)
    freqs[0] = 1.0 / n_points
    amplitude = freqs ** (-beta / 2.0)
    shape = (n_samples, n_dims, len(freqs))
    real = torch.randn(shape, generator=generator, dtype=torch.float64) * amplitude
    imag = torch.randn(shape, generator=generator, dtype=torch.float64) * amplitude
    # The DC term (and the Nyquist term for even lengths) must be real for a real series.
    imag[..., 0] = 0
    power = amplitude**2
    if n_points % 2 == 0:
        imag[..., -1] = 0
        variance = power[0] + 4 * power[1:-1].sum() + power[-1]
    else:
        variance = power[0] + 4 * power[1:].sum()
    # y_t = (S_0 + sum_k 2 Re(S_k e^{2 pi i k t / K}) + S_{K/2} (-1)^t) / K: each interior bin adds 4 |a_k|^2 / K^2.
    series = torch.fft.irfft(torch.complex(real, imag), n=n_points) * n_points / variance.sqrt()
    return series.transpose(1, 2).float()
