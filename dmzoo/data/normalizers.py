"""Normalisers fitted on a dataset and kept as module buffers, so a checkpoint carries them.

* :class:`GaussianNormalizer` — ``(x - mean) / std`` (Diffuser, DQL, IDQL);
* :class:`MinMaxNormalizer` — affine map of ``[min, max]`` onto ``[-1, 1]`` (Diffusion Policy);
* :class:`CDFNormalizer` — empirical CDF per dimension mapped onto ``[-1, 1]``, piecewise linear
  between quantile knots and linearly extrapolated outside them, so it is invertible everywhere
  (Decision Diffuser / DiffuserLite style for skewed state dimensions).

All statistics are per feature over the trailing ``feature_shape`` dimensions. To restore one
from a checkpoint, build it with the same ``feature_shape`` (and ``num_knots``) and call
``load_state_dict``; :func:`make_normalizer` builds and fits one by name.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch import nn

NORMALIZER_KINDS = ("gaussian", "minmax", "cdf", "identity")


def _as_tensor(x: Any, like: torch.Tensor) -> torch.Tensor:
    if isinstance(x, np.ndarray):
        x = torch.from_numpy(x)
    return torch.as_tensor(x).to(device=like.device)


def _flatten_features(x: Any, feature_shape: tuple[int, ...]) -> np.ndarray:
    arr = np.asarray(x.detach().cpu().numpy() if isinstance(x, torch.Tensor) else x, dtype=np.float64)
    n = len(feature_shape)
    if tuple(arr.shape[arr.ndim - n:]) != feature_shape:
        raise ValueError(f"data of shape {arr.shape} does not end in the normaliser's feature shape {feature_shape}")
    flat = arr.reshape(-1, *feature_shape)
    if flat.shape[0] == 0:
        raise ValueError("cannot fit a normaliser on empty data")
    if not np.all(np.isfinite(flat)):
        raise ValueError("cannot fit a normaliser on data containing NaN or inf")
    return flat


class Normalizer(nn.Module):
    """Base class: ``normalize`` (also ``forward``), ``unnormalize`` and ``fit`` on data."""

    def __init__(self, feature_shape: int | tuple[int, ...]) -> None:
        super().__init__()
        self.feature_shape = (feature_shape,) if isinstance(feature_shape, int) else tuple(feature_shape)

    def fit(self, data: Any) -> Normalizer:
        raise NotImplementedError

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def unnormalize(self, z: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.normalize(x)

    def extra_repr(self) -> str:
        return f"feature_shape={self.feature_shape}"


class IdentityNormalizer(Normalizer):
    """No-op, for keys that are used raw (or normalised elsewhere, such as images)."""

    def fit(self, data: Any) -> IdentityNormalizer:
        return self

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        return x

    def unnormalize(self, z: torch.Tensor) -> torch.Tensor:
        return z


class GaussianNormalizer(Normalizer):
    """``z = (x - mean) / std``; dimensions with ``std < eps`` use ``std = 1``."""

    def __init__(self, feature_shape: int | tuple[int, ...], eps: float = 1e-6) -> None:
        super().__init__(feature_shape)
        self.eps = float(eps)
        self.register_buffer("mean", torch.zeros(self.feature_shape))
        self.register_buffer("std", torch.ones(self.feature_shape))

    def fit(self, data: Any) -> GaussianNormalizer:
        flat = _flatten_features(data, self.feature_shape)
        std = flat.std(axis=0)
        self.mean.copy_(torch.from_numpy(flat.mean(axis=0)))
        self.std.copy_(torch.from_numpy(np.where(std < self.eps, 1.0, std)))
        return self

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        x = _as_tensor(x, self.mean)
        return (x - self.mean.to(x.dtype)) / self.std.to(x.dtype)

    def unnormalize(self, z: torch.Tensor) -> torch.Tensor:
        z = _as_tensor(z, self.mean)
        return z * self.std.to(z.dtype) + self.mean.to(z.dtype)


class MinMaxNormalizer(Normalizer):
    """``z = scale * x + offset`` mapping ``[min, max]`` onto ``[-1, 1]``.

    A constant dimension (``max - min < eps``) is only shifted to 0, as diffusion_policy does.
    """

    def __init__(self, feature_shape: int | tuple[int, ...], eps: float = 1e-6) -> None:
        super().__init__(feature_shape)
        self.eps = float(eps)
        self.register_buffer("scale", torch.ones(self.feature_shape))
        self.register_buffer("offset", torch.zeros(self.feature_shape))
        self.register_buffer("data_min", torch.full(self.feature_shape, -1.0))
        self.register_buffer("data_max", torch.ones(self.feature_shape))

    def fit(self, data: Any) -> MinMaxNormalizer:
        flat = _flatten_features(data, self.feature_shape)
        lo, hi = flat.min(axis=0), flat.max(axis=0)
        span = hi - lo
        const = span < self.eps
        scale = np.where(const, 1.0, 2.0 / np.where(const, 1.0, span))
        offset = np.where(const, -lo, -1.0 - lo * scale)
        for buf, val in ((self.scale, scale), (self.offset, offset), (self.data_min, lo), (self.data_max, hi)):
            buf.copy_(torch.from_numpy(val))
        return self

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        x = _as_tensor(x, self.scale)
        return x * self.scale.to(x.dtype) + self.offset.to(x.dtype)

    def unnormalize(self, z: torch.Tensor) -> torch.Tensor:
        z = _as_tensor(z, self.scale)
        return (z - self.offset.to(z.dtype)) / self.scale.to(z.dtype)


class CDFNormalizer(Normalizer):
    """Empirical CDF per feature onto ``[-1, 1]`` through ``num_knots`` quantile knots.

    Knots are made strictly increasing (ties from discrete data are spread by a tiny step), so
    the map is a strictly increasing piecewise-linear function with an exact inverse; outside the
    data range it extends the first/last segment linearly.
    """

    def __init__(self, feature_shape: int | tuple[int, ...], num_knots: int = 1001) -> None:
        super().__init__(feature_shape)
        if num_knots < 2:
            raise ValueError(f"num_knots must be >= 2, got {num_knots}")
        self.num_knots = int(num_knots)
        d = int(np.prod(self.feature_shape))
        # float64: knots spread by tiny steps must stay distinct (float32 would merge them).
        self.register_buffer("knots", torch.linspace(-1.0, 1.0, self.num_knots, dtype=torch.float64).repeat(d, 1))

    def fit(self, data: Any) -> CDFNormalizer:
        flat = _flatten_features(data, self.feature_shape).reshape(-1, self.knots.shape[0])
        q = np.quantile(flat, np.linspace(0.0, 1.0, self.num_knots), axis=0).T  # (D, K)
        span = q[:, -1:] - q[:, :1]
        step = 1e-6 * (np.abs(span) + 1.0) / self.num_knots
        knots = np.maximum.accumulate(q, axis=1) + np.arange(self.num_knots)[None, :] * step
        self.knots.copy_(torch.from_numpy(knots))
        return self

    def _flat(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Size]:
        shape = x.shape
        return x.reshape(-1, self.knots.shape[0]).T.contiguous(), shape  # (D, N)

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        x = _as_tensor(x, self.knots)
        knots = self.knots.to(torch.float64)
        flat, shape = self._flat(x.to(torch.float64))
        k = self.num_knots
        hi = torch.searchsorted(knots, flat).clamp(1, k - 1)
        lo = hi - 1
        x0, x1 = knots.gather(1, lo), knots.gather(1, hi)
        u = (lo.to(flat.dtype) + (flat - x0) / (x1 - x0).clamp_min(1e-300)) / (k - 1)
        return (2.0 * u - 1.0).T.reshape(shape).to(x.dtype)

    def unnormalize(self, z: torch.Tensor) -> torch.Tensor:
        z = _as_tensor(z, self.knots)
        knots = self.knots.to(torch.float64)
        flat, shape = self._flat(z.to(torch.float64))
        k = self.num_knots
        pos = (flat + 1.0) / 2.0 * (k - 1)
        lo = pos.floor().clamp(0, k - 2).long()
        frac = pos - lo.to(pos.dtype)
        x0, x1 = knots.gather(1, lo), knots.gather(1, lo + 1)
        return (x0 + frac * (x1 - x0)).T.reshape(shape).to(z.dtype)

    def extra_repr(self) -> str:
        return f"feature_shape={self.feature_shape}, num_knots={self.num_knots}"


def make_normalizer(kind: str, data: Any = None, feature_shape: int | tuple[int, ...] | None = None,
                    num_knots: int = 1001) -> Normalizer:
    """Build a normaliser by name (``gaussian``, ``minmax``, ``cdf``, ``identity``), fitted on ``data``.

    ``feature_shape`` defaults to the last dimension of ``data``; without ``data`` the normaliser
    is built unfitted (to receive a ``load_state_dict``).
    """
    if kind not in NORMALIZER_KINDS:
        raise ValueError(f"normaliser kind must be one of {NORMALIZER_KINDS}, got {kind!r}")
    if feature_shape is None:
        if data is None:
            raise ValueError("make_normalizer needs data or feature_shape")
        feature_shape = tuple(np.shape(data)[-1:])
    norm: Normalizer
    if kind == "gaussian":
        norm = GaussianNormalizer(feature_shape)
    elif kind == "minmax":
        norm = MinMaxNormalizer(feature_shape)
    elif kind == "cdf":
        norm = CDFNormalizer(feature_shape, num_knots=num_knots)
    else:
        norm = IdentityNormalizer(feature_shape)
    return norm.fit(data) if data is not None else norm
