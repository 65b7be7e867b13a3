"""Embeddings of the diffusion time, selectable by name so any denoiser works with any diffusion family.

The time a family feeds its network can be any real number: a VP continuous time in [0, 1], a discrete
level up to ~1000, EDM's ``c_noise = ln(sigma) / 4`` (negative for small sigma) or a rectified-flow time
in [0, 1]. Every embedding here is a smooth bounded function of ``t`` (cosines and sines), so it is
defined for all of these. ``scale`` multiplies ``t`` first, e.g. ``scale=1000`` lets a sinusoidal
embedding built for discrete levels see a continuous time in [0, 1] at the same resolution.
"""

from __future__ import annotations

import math

import torch
from torch import nn

TIME_EMBEDDINGS = ("sinusoidal", "fourier", "learned_fourier")
# Names other libraries use for the same embeddings.
_ALIASES = {"positional": "sinusoidal", "untrainable_fourier": "fourier"}


def _check_time(t: torch.Tensor) -> torch.Tensor:
    if t.dim() == 2 and t.shape[1] == 1:
        t = t[:, 0]
    if t.dim() != 1:
        raise ValueError(f"diffusion time must have shape (batch,), got {tuple(t.shape)}")
    # float64 times stay float64 (double-precision networks); everything else is computed in float32.
    return t if t.dtype == torch.float64 else t.float()


class SinusoidalEmbedding(nn.Module):
    """Transformer-style positional embedding of ``t``: cosines and sines at geometric frequencies.

    Frequencies run from 1 down to ``1 / max_period`` (DDPM / Diffuser / Diffusion Policy use 10000).
    Output shape: ``(batch, dim)``.
    """

    def __init__(self, dim: int, max_period: float = 10000.0, scale: float = 1.0) -> None:
        super().__init__()
        if dim < 2 or dim % 2:
            raise ValueError(f"time embedding dim must be an even number >= 2, got {dim}")
        if max_period <= 1.0:
            raise ValueError(f"max_period must be > 1, got {max_period}")
        self.dim = dim
        self.scale = float(scale)
        half = dim // 2
        freqs = torch.exp(-math.log(max_period) * torch.arange(half, dtype=torch.float32) / half)
        # Derived from the constructor arguments, so not part of the checkpoint.
        self.register_buffer("freqs", freqs, persistent=False)

    def forward(self, t: torch.Tensor) -> torch.Tensor:
        # float32 arithmetic even in a half-precision network: t * freq for t ~ 1000 needs the mantissa.
        t = _check_time(t)
        args = self.scale * t[:, None] * self.freqs.to(t.dtype)[None, :]
        return torch.cat([torch.cos(args), torch.sin(args)], dim=-1)


class FourierEmbedding(nn.Module):
    """Random Fourier features ``[cos(2 pi w t), sin(2 pi w t)]`` with ``w ~ N(0, std^2)`` (NCSN++ / EDM).

    ``learned=False`` keeps ``w`` fixed (a persistent buffer, so a checkpoint restores the same
    features); ``learned=True`` makes ``w`` a trained parameter. ``w`` is drawn from a generator
    seeded with ``seed`` so two networks built with the same arguments embed time identically.
    """

    def __init__(
        self, dim: int, std: float = 16.0, learned: bool = False, scale: float = 1.0, seed: int = 0
    ) -> None:
        super().__init__()
        if dim < 2 or dim % 2:
            raise ValueError(f"time embedding dim must be an even number >= 2, got {dim}")
        if std <= 0:
            raise ValueError(f"Fourier feature std must be > 0, got {std}")
        self.dim = dim
        self.scale = float(scale)
        self.learned = learned
        generator = torch.Generator().manual_seed(seed)
        weight = torch.randn(dim // 2, generator=generator) * std
        if learned:
            self.weight = nn.Parameter(weight)
        else:
            self.register_buffer("weight", weight)

    def forward(self, t: torch.Tensor) -> torch.Tensor:
        t = _check_time(t)
        args = 2.0 * math.pi * self.scale * t[:, None] * self.weight.to(t.dtype)[None, :]
        return torch.cat([torch.cos(args), torch.sin(args)], dim=-1)


def build_time_embedding(
    kind: str, dim: int, scale: float = 1.0, max_period: float = 10000.0, std: float = 16.0
) -> nn.Module:
    """Build a time embedding by name: ``"sinusoidal"`` (alias ``"positional"``), ``"fourier"``
    (fixed random features, alias ``"untrainable_fourier"``) or ``"learned_fourier"``."""
    name = _ALIASES.get(kind, kind)
    if name == "sinusoidal":
        return SinusoidalEmbedding(dim, max_period=max_period, scale=scale)
    if name == "fourier":
        return FourierEmbedding(dim, std=std, learned=False, scale=scale)
    if name == "learned_fourier":
        return FourierEmbedding(dim, std=std, learned=True, scale=scale)
    raise ValueError(f"unknown time embedding {kind!r}; expected one of {TIME_EMBEDDINGS + tuple(_ALIASES)}")
