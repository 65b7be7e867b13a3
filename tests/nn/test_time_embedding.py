"""Time embeddings: exact values, any real time, fixed vs learned Fourier features."""

from __future__ import annotations

import math

import pytest
import torch

from dmzoo.nn import FourierEmbedding, SinusoidalEmbedding, build_time_embedding


def test_sinusoidal_matches_the_formula():
    emb = SinusoidalEmbedding(8, max_period=10000.0)
    t = torch.tensor([0.0, 3.0, -0.7])
    out = emb(t)
    for i, ti in enumerate(t.tolist()):
        for k in range(4):
            freq = 10000.0 ** (-k / 4)
            assert out[i, k].item() == pytest.approx(math.cos(ti * freq), abs=1e-6)
            assert out[i, 4 + k].item() == pytest.approx(math.sin(ti * freq), abs=1e-6)


def test_scale_multiplies_time():
    torch.testing.assert_close(SinusoidalEmbedding(16, scale=1000.0)(torch.tensor([0.25])), SinusoidalEmbedding(16)(torch.tensor([250.0])))


def test_fourier_fixed_and_learned():
    fixed, learned = FourierEmbedding(16, std=4.0), FourierEmbedding(16, std=4.0, learned=True)
    t = torch.tensor([-2.0, 0.0, 0.3, 1000.0])
    out = fixed(t)
    assert out.shape == (4, 16) and out.abs().max() <= 1.0
    torch.testing.assert_close(out[1], torch.cat([torch.ones(8), torch.zeros(8)]))  # t = 0
    assert list(fixed.parameters()) == [] and "weight" in fixed.state_dict()
    torch.testing.assert_close(fixed.weight, learned.weight)  # same seed, same features
    learned(t).sum().backward()
    assert learned.weight.grad is not None and learned.weight.grad.abs().max() > 0
    # cos^2 + sin^2 = 1 per frequency
    torch.testing.assert_close(out[:, :8] ** 2 + out[:, 8:] ** 2, torch.ones(4, 8))


def test_builder_names_and_errors():
    assert isinstance(build_time_embedding("positional", 8), SinusoidalEmbedding)
    assert isinstance(build_time_embedding("untrainable_fourier", 8), FourierEmbedding)
    assert build_time_embedding("learned_fourier", 8).learned
    with pytest.raises(ValueError, match="unknown time embedding 'gaussian'"):
        build_time_embedding("gaussian", 8)
    with pytest.raises(ValueError, match="even number"):
        SinusoidalEmbedding(7)
    with pytest.raises(ValueError, match=r"shape \(batch,\)"):
        SinusoidalEmbedding(8)(torch.zeros(2, 3))
