"""MLP denoisers of the RL diffusion policies: ``DQL_MLP`` (DQL / EDP), ``LNResnet`` (IDQL / SynthER)
and ``SfBC_UNet`` (SfBC / QGPO).

They see one sample as a vector: ``x`` is ``(batch, x_dim)``, or ``(batch, horizon, dim)`` with
``horizon * dim == x_dim`` (flattened and restored). The condition is a ``(batch, cond_dim)``
embedding (a token condition is flattened); ``cond_dim=0`` builds an unconditional network.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from .base import Denoiser
from .common import check_time, flat_sample, mlp, vector_condition
from .registry import DENOISERS
from .time_embedding import build_time_embedding


@DENOISERS.register("DQL_MLP")
class DQLMlp(Denoiser):
    """DQL's noise network: time MLP, then ``[x, t_emb, condition]`` through three 256-wide Mish layers.

    Args: ``x_dim`` sample size, ``cond_dim`` condition size (the observation in DQL), ``time_dim``
    time embedding size (16 in DQL), ``hidden_dim`` width, ``n_layers`` hidden layers.
    """

    def __init__(
        self,
        x_dim: int,
        cond_dim: int = 0,
        time_dim: int = 16,
        hidden_dim: int = 256,
        n_layers: int = 3,
        time_embedding: str = "sinusoidal",
        time_scale: float = 1.0,
    ) -> None:
        super().__init__()
        self.x_dim, self.cond_dim = x_dim, cond_dim
        self.time_embedding = build_time_embedding(time_embedding, time_dim, scale=time_scale)
        self.time_mlp = nn.Sequential(nn.Linear(time_dim, 2 * time_dim), nn.Mish(), nn.Linear(2 * time_dim, time_dim))
        self.net = mlp(x_dim + time_dim + cond_dim, [hidden_dim] * n_layers, x_dim, act="mish")

    def forward(self, x: torch.Tensor, t: torch.Tensor, condition: torch.Tensor | None = None) -> torch.Tensor:
        flat, shape = flat_sample(x, self.x_dim, type(self).__name__)
        check_time(t, x.shape[0], type(self).__name__)
        parts = [flat, self.time_mlp(self.time_embedding(t).to(flat.dtype))]
        cond = vector_condition(condition, self.cond_dim, x.shape[0], flat, type(self).__name__)
        if cond is not None:
            parts.append(cond)
        return self.net(torch.cat(parts, dim=-1)).reshape(shape)


class _LNResidualBlock(nn.Module):
    """IDQL's block: ``h + W2 mish(W1 LayerNorm(Dropout(h)))`` with a 4x wider inner layer."""

    def __init__(self, hidden_dim: int, dropout: float) -> None:
        super().__init__()
        self.net = nn.Sequential(
            nn.Dropout(dropout),
            nn.LayerNorm(hidden_dim),
            nn.Linear(hidden_dim, 4 * hidden_dim),
            nn.Mish(),
            nn.Linear(4 * hidden_dim, hidden_dim),
        )

    def forward(self, h: torch.Tensor) -> torch.Tensor:
        return h + self.net(h)


@DENOISERS.register("LNResnet", "IDQL_MLP")
class LNResnet(Denoiser):
    """IDQL's residual MLP with LayerNorm and dropout (also SynthER's denoiser at larger width).

    ``[x, time_mlp(t_emb), condition]`` -> Linear -> ``n_blocks`` LN-residual blocks -> Mish -> Linear.
    Defaults are IDQL's (hidden 256, 3 blocks, dropout 0.1, time embedding 64): about 1.6 M parameters.
    """

    def __init__(
        self,
        x_dim: int,
        cond_dim: int = 0,
        emb_dim: int = 64,
        hidden_dim: int = 256,
        n_blocks: int = 3,
        dropout: float = 0.1,
        time_embedding: str = "sinusoidal",
        time_scale: float = 1.0,
    ) -> None:
        super().__init__()
        if not 0.0 <= dropout < 1.0:
            raise ValueError(f"dropout must be in [0, 1), got {dropout}")
        self.x_dim, self.cond_dim = x_dim, cond_dim
        self.time_embedding = build_time_embedding(time_embedding, emb_dim, scale=time_scale)
        self.time_mlp = nn.Sequential(nn.Linear(emb_dim, 2 * emb_dim), nn.Mish(), nn.Linear(2 * emb_dim, emb_dim))
        self.affine_in = nn.Linear(x_dim + emb_dim + cond_dim, hidden_dim)
        self.blocks = nn.Sequential(*[_LNResidualBlock(hidden_dim, dropout) for _ in range(n_blocks)])
        self.affine_out = nn.Sequential(nn.Mish(), nn.Linear(hidden_dim, x_dim))

    def forward(self, x: torch.Tensor, t: torch.Tensor, condition: torch.Tensor | None = None) -> torch.Tensor:
        flat, shape = flat_sample(x, self.x_dim, type(self).__name__)
        check_time(t, x.shape[0], type(self).__name__)
        parts = [flat, self.time_mlp(self.time_embedding(t).to(flat.dtype))]
        cond = vector_condition(condition, self.cond_dim, x.shape[0], flat, type(self).__name__)
        if cond is not None:
            parts.append(cond)
        h = self.blocks(self.affine_in(torch.cat(parts, dim=-1)))
        return self.affine_out(h).reshape(shape)


class _SfBCBlock(nn.Module):
    """``silu(W2 (silu(W1 h) + Wc c)) + skip(h)``: the embedding enters every block additively."""

    def __init__(self, in_dim: int, out_dim: int, emb_dim: int) -> None:
        super().__init__()
        self.linear1 = nn.Sequential(nn.Linear(in_dim, out_dim), nn.SiLU())
        self.linear2 = nn.Sequential(nn.Linear(out_dim, out_dim), nn.SiLU())
        self.emb = nn.Linear(emb_dim, out_dim)
        self.skip = nn.Linear(in_dim, out_dim) if in_dim != out_dim else nn.Identity()

    def forward(self, h: torch.Tensor, emb: torch.Tensor) -> torch.Tensor:
        return self.linear2(self.linear1(h) + self.emb(emb)) + self.skip(h)


@DENOISERS.register("SfBC_UNet")
class SfBCUNet(Denoiser):
    """SfBC's score network: an MLP "U-Net" (down blocks 512-256-128, a middle block, up blocks with
    skip concatenation) where the time + condition embedding enters every block.

    The condition is projected to ``emb_dim`` and added to the time embedding. SfBC uses fixed
    Gaussian Fourier time features, the default here.
    """

    def __init__(
        self,
        x_dim: int,
        cond_dim: int = 0,
        emb_dim: int = 64,
        hidden_dims: Sequence[int] = (512, 256, 128),
        time_embedding: str = "fourier",
        time_scale: float = 1.0,
    ) -> None:
        super().__init__()
        if len(hidden_dims) < 1:
            raise ValueError(f"SfBCUNet needs at least one hidden dim, got {list(hidden_dims)}")
        self.x_dim, self.cond_dim = x_dim, cond_dim
        hidden_dims = list(hidden_dims)
        self.time_embedding = build_time_embedding(time_embedding, emb_dim, scale=time_scale)
        self.time_mlp = nn.Sequential(nn.Linear(emb_dim, emb_dim), nn.SiLU(), nn.Linear(emb_dim, emb_dim))
        self.cond_proj = nn.Linear(cond_dim, emb_dim) if cond_dim else None
        self.down = nn.ModuleList()
        dim = x_dim
        for hidden in hidden_dims:
            self.down.append(_SfBCBlock(dim, hidden, emb_dim))
            dim = hidden
        self.mid = _SfBCBlock(dim, dim, emb_dim)
        self.up = nn.ModuleList()
        for skip_dim, out_dim in zip(reversed(hidden_dims[1:]), reversed(hidden_dims[:-1])):
            self.up.append(_SfBCBlock(dim + skip_dim, out_dim, emb_dim))
            dim = out_dim
        self.out = nn.Linear(dim, x_dim)

    def forward(self, x: torch.Tensor, t: torch.Tensor, condition: torch.Tensor | None = None) -> torch.Tensor:
        flat, shape = flat_sample(x, self.x_dim, type(self).__name__)
        check_time(t, x.shape[0], type(self).__name__)
        emb = self.time_mlp(self.time_embedding(t).to(flat.dtype))
        cond = vector_condition(condition, self.cond_dim, x.shape[0], flat, type(self).__name__)
        if cond is not None:
            emb = emb + self.cond_proj(cond)
        h, skips = flat, []
        for block in self.down:
            h = block(h, emb)
            skips.append(h)
        h = self.mid(h, emb)
        # Up block i concatenates the down output of the same width, deepest first; the widest
        # (first) down output only feeds the next down block.
        for block in self.up:
            h = block(torch.cat([h, skips.pop()], dim=-1), emb)
        return self.out(h).reshape(shape)
