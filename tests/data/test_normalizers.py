"""Normalisers: exact inversion, target ranges, state-dict round trip."""

from __future__ import annotations

import io

import numpy as np
import pytest
import torch
from torch import nn

from dmzoo.data.normalizers import (CDFNormalizer, GaussianNormalizer, MinMaxNormalizer, make_normalizer)


def _data(n=4000, seed=0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.stack([rng.normal(3.0, 2.0, n), rng.exponential(1.0, n), rng.integers(0, 3, n).astype(float),
                     np.full(n, 7.0)], axis=1).astype(np.float32)


@pytest.mark.parametrize("kind", ["gaussian", "minmax", "cdf"])
def test_inverts_exactly_and_survives_state_dict(kind):
    x = torch.from_numpy(_data())
    norm = make_normalizer(kind, x.numpy())
    z = norm.normalize(x)
    assert torch.isfinite(z).all()
    torch.testing.assert_close(norm.unnormalize(z), x, rtol=1e-5, atol=1e-5)
    # points outside the fitted range invert too
    far = x[:10] * 3.0 - 5.0
    torch.testing.assert_close(norm.unnormalize(norm.normalize(far)), far, rtol=1e-5, atol=1e-4)

    holder = nn.Module()
    holder.norm = norm
    buf = io.BytesIO()
    torch.save(holder.state_dict(), buf)
    fresh = nn.Module()
    fresh.norm = make_normalizer(kind, feature_shape=(4,))
    buf.seek(0)
    fresh.load_state_dict(torch.load(buf, weights_only=True))
    torch.testing.assert_close(fresh.norm.normalize(x), z)


def test_gaussian_statistics():
    x = _data()
    z = GaussianNormalizer(4).fit(x).normalize(torch.from_numpy(x)).double()
    torch.testing.assert_close(z[:, :3].mean(0), torch.zeros(3, dtype=torch.float64), atol=1e-4, rtol=0)
    torch.testing.assert_close(z[:, :3].std(0, unbiased=False), torch.ones(3, dtype=torch.float64), atol=1e-4, rtol=0)
    assert torch.all(z[:, 3] == 0)  # constant column: shifted, not blown up


def test_minmax_maps_onto_unit_interval():
    x = _data()
    z = MinMaxNormalizer(4).fit(x).normalize(torch.from_numpy(x))
    torch.testing.assert_close(z[:, :3].min(0).values, -torch.ones(3), atol=1e-6, rtol=0)
    torch.testing.assert_close(z[:, :3].max(0).values, torch.ones(3), atol=1e-6, rtol=0)
    assert torch.all(z[:, 3] == 0)


def test_cdf_is_uniform_on_continuous_data():
    x = _data(n=20000)
    z = CDFNormalizer(4, num_knots=201).fit(x).normalize(torch.from_numpy(x))
    # empirical CDF of a continuous variable is uniform on [-1, 1]: quartiles at -0.5, 0, 0.5
    for col in (0, 1):
        q = np.quantile(z[:, col].numpy(), [0.25, 0.5, 0.75])
        np.testing.assert_allclose(q, [-0.5, 0.0, 0.5], atol=0.01)
    assert z[:, :2].min() >= -1.0 - 1e-6 and z[:, :2].max() <= 1.0 + 1e-6


def test_feature_shape_and_bad_data():
    seq = np.random.default_rng(1).normal(size=(10, 16, 3))  # (batch, horizon, dim): stats per dim
    norm = GaussianNormalizer(3).fit(seq)
    assert norm.mean.shape == (3,)
    with pytest.raises(ValueError, match="feature shape"):
        GaussianNormalizer(5).fit(seq)
    with pytest.raises(ValueError, match="NaN"):
        MinMaxNormalizer(1).fit(np.array([[0.0], [np.nan]]))
    with pytest.raises(ValueError, match="kind"):
        make_normalizer("zscore", seq)
