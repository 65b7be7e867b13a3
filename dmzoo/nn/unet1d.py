"""Temporal 1-D U-Nets: ``Janner_UNet1d`` (Diffuser) and ``Chi_UNet1d`` (Diffusion Policy, FiLM).

Both convolve over the horizon of ``x`` ``(batch, horizon, x_dim)``. Level ``i`` has
``model_dim * dim_mult[i]`` channels (Diffuser's D4RL U-Nets are ``model_dim=32`` with
``dim_mult=(1, 2, 4, 8)`` or ``(1, 4, 8)``; Diffusion Policy's is ``model_dim=256,
dim_mult=(1, 2, 4)``, i.e. down_dims 256-512-1024). Every level but the last halves the horizon, so the networks run at any horizon
divisible by ``2 ** (len(dim_mult) - 1)``, not only the one they were trained at.

The time embedding goes through an MLP; a ``(batch, cond_dim)`` condition is projected to ``emb_dim``
and concatenated to it. The Janner blocks add the joint embedding to the features (bias only), the
Chi blocks use it as FiLM (per-channel scale and bias), which is what makes Chi_UNet1d respond
strongly to observation conditions.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from .base import Denoiser
from .common import check_sequence, check_time, group_norm, vector_condition
from .registry import DENOISERS
from .time_embedding import build_time_embedding


class Conv1dBlock(nn.Sequential):
    """Conv1d -> GroupNorm(8) -> Mish, length-preserving."""

    def __init__(self, in_dim: int, out_dim: int, kernel_size: int) -> None:
        super().__init__(nn.Conv1d(in_dim, out_dim, kernel_size, padding=kernel_size // 2), group_norm(out_dim, 8), nn.Mish())


class ResidualBlock1d(nn.Module):
    """Two conv blocks with the embedding injected after the first: added (``film=False``, Janner)
    or as FiLM scale and bias (``film=True``, Chi); a 1x1 conv on the skip when widths differ."""

    def __init__(self, in_dim: int, out_dim: int, emb_dim: int, kernel_size: int, film: bool) -> None:
        super().__init__()
        self.film = film
        self.block1 = Conv1dBlock(in_dim, out_dim, kernel_size)
        self.block2 = Conv1dBlock(out_dim, out_dim, kernel_size)
        self.emb = nn.Sequential(nn.Mish(), nn.Linear(emb_dim, 2 * out_dim if film else out_dim))
        self.skip = nn.Conv1d(in_dim, out_dim, 1) if in_dim != out_dim else nn.Identity()

    def forward(self, h: torch.Tensor, emb: torch.Tensor) -> torch.Tensor:
        out = self.block1(h)
        e = self.emb(emb)[:, :, None]
        if self.film:
            scale, bias = e.chunk(2, dim=1)
            out = scale * out + bias
        else:
            out = out + e
        return self.block2(out) + self.skip(h)


class Downsample1d(nn.Conv1d):
    """Strided conv halving the length (``ceil(L / 2)``)."""

    def __init__(self, dim: int) -> None:
        super().__init__(dim, dim, 3, stride=2, padding=1)


class Upsample1d(nn.ConvTranspose1d):
    """Transposed conv doubling the length."""

    def __init__(self, dim: int) -> None:
        super().__init__(dim, dim, 4, stride=2, padding=1)


class LinearAttention1d(nn.Module):
    """Diffuser's optional residual linear attention over the horizon (pre-normalised per channel)."""

    def __init__(self, dim: int, heads: int = 4, head_dim: int = 32) -> None:
        super().__init__()
        self.heads, self.scale = heads, head_dim**-0.5
        self.norm = nn.GroupNorm(1, dim)
        self.to_qkv = nn.Conv1d(dim, 3 * heads * head_dim, 1, bias=False)
        self.to_out = nn.Conv1d(heads * head_dim, dim, 1)

    def forward(self, h: torch.Tensor) -> torch.Tensor:
        b, _, n = h.shape
        q, k, v = (z.reshape(b, self.heads, -1, n) for z in self.to_qkv(self.norm(h)).chunk(3, dim=1))
        context = torch.einsum("bhdn,bhen->bhde", k.softmax(dim=-1), v)
        out = torch.einsum("bhde,bhdn->bhen", context, q * self.scale).reshape(b, -1, n)
        return h + self.to_out(out)


def level_dims(model_dim: int, dim_mult: Sequence[int], owner: str) -> list[int]:
    """Channel width of each U-Net level, validated."""
    if model_dim <= 0 or not dim_mult or any(m <= 0 for m in dim_mult):
        raise ValueError(f"{owner} needs model_dim > 0 and positive dim_mult, got {model_dim} and {list(dim_mult)}")
    return [model_dim * m for m in dim_mult]


def check_horizon(horizon: int, n_down: int, owner: str) -> None:
    """A horizon the down/up-sampling path can restore exactly."""
    factor = 2**n_down
    if horizon % factor:
        raise ValueError(
            f"{owner} with {n_down + 1} levels needs a horizon divisible by {factor}, got horizon {horizon}"
        )


class _UNet1d(Denoiser):
    """The U-Net shared by the Janner and Chi variants (they differ in how the embedding enters)."""

    film = False

    def __init__(
        self,
        x_dim: int,
        cond_dim: int,
        model_dim: int,
        emb_dim: int,
        dim_mult: Sequence[int],
        kernel_size: int,
        attention: bool,
        time_embedding: str,
        time_scale: float,
    ) -> None:
        super().__init__()
        name = type(self).__name__
        if kernel_size < 1 or kernel_size % 2 == 0:
            raise ValueError(f"{name} needs an odd kernel_size, got {kernel_size}")
        self.x_dim, self.cond_dim = x_dim, cond_dim
        widths = level_dims(model_dim, dim_mult, name)
        self.n_down = len(widths) - 1
        self.time_embedding = build_time_embedding(time_embedding, emb_dim, scale=time_scale)
        self.time_mlp = nn.Sequential(nn.Linear(emb_dim, 4 * emb_dim), nn.Mish(), nn.Linear(4 * emb_dim, emb_dim))
        self.cond_proj = nn.Linear(cond_dim, emb_dim) if cond_dim else None
        block_emb = 2 * emb_dim if cond_dim else emb_dim

        def block(i: int, o: int) -> ResidualBlock1d:
            return ResidualBlock1d(i, o, block_emb, kernel_size, self.film)

        def attn(dim: int) -> nn.Module:
            return LinearAttention1d(dim) if attention else nn.Identity()

        dims = [x_dim, *widths]
        self.downs = nn.ModuleList()
        for level, (d_in, d_out) in enumerate(zip(dims[:-1], dims[1:])):
            last = level == self.n_down
            self.downs.append(nn.ModuleList([block(d_in, d_out), block(d_out, d_out), attn(d_out),
                                             nn.Identity() if last else Downsample1d(d_out)]))
        mid = widths[-1]
        self.mid = nn.ModuleList([block(mid, mid), attn(mid), block(mid, mid)])
        self.ups = nn.ModuleList()
        for d_out, d_in in zip(reversed(widths[1:]), reversed(widths[:-1])):
            self.ups.append(nn.ModuleList([block(2 * d_out, d_in), block(d_in, d_in), attn(d_in), Upsample1d(d_in)]))
        self.final = nn.Sequential(Conv1dBlock(widths[0], widths[0], kernel_size), nn.Conv1d(widths[0], x_dim, 1))

    def embed(self, t: torch.Tensor, condition: torch.Tensor | None, like: torch.Tensor) -> torch.Tensor:
        """The joint time (+ condition) embedding every block receives."""
        emb = self.time_mlp(self.time_embedding(t).to(like.dtype))
        cond = vector_condition(condition, self.cond_dim, like.shape[0], like, type(self).__name__)
        if cond is not None:
            emb = torch.cat([emb, self.cond_proj(cond)], dim=-1)
        return emb

    def forward(self, x: torch.Tensor, t: torch.Tensor, condition: torch.Tensor | None = None) -> torch.Tensor:
        name = type(self).__name__
        check_sequence(x, self.x_dim, name)
        check_time(t, x.shape[0], name)
        check_horizon(x.shape[1], self.n_down, name)
        emb = self.embed(t, condition, x)
        h = x.transpose(1, 2)
        skips = []
        for block1, block2, attn, down in self.downs:
            h = attn(block2(block1(h, emb), emb))
            skips.append(h)
            h = down(h)
        block1, attn, block2 = self.mid
        h = block2(attn(block1(h, emb)), emb)
        # Up block i takes the skip of level n_down - i (deepest first); level 0's output is not reused,
        # as in the source networks.
        for block1, block2, attn, up in self.ups:
            h = up(attn(block2(block1(torch.cat([h, skips.pop()], dim=1), emb), emb)))
        return self.final(h).transpose(1, 2)


@DENOISERS.register("Janner_UNet1d")
class JannerUNet1d(_UNet1d):
    """Diffuser's temporal U-Net (additive time / condition embedding, optional linear attention).

    Defaults are Diffuser's locomotion setting: ``model_dim=emb_dim=32``, ``dim_mult=(1, 2, 4, 8)``,
    ``kernel_size=5`` (3.96 M parameters for walker2d transitions, x_dim 23; horizons divisible by 8).
    """

    film = False

    def __init__(
        self,
        x_dim: int,
        cond_dim: int = 0,
        model_dim: int = 32,
        emb_dim: int = 32,
        dim_mult: Sequence[int] = (1, 2, 4, 8),
        kernel_size: int = 5,
        attention: bool = False,
        time_embedding: str = "sinusoidal",
        time_scale: float = 1.0,
    ) -> None:
        super().__init__(x_dim, cond_dim, model_dim, emb_dim, dim_mult, kernel_size, attention, time_embedding, time_scale)


@DENOISERS.register("Chi_UNet1d")
class ChiUNet1d(_UNet1d):
    """Diffusion Policy's conditional U-Net: FiLM conditioning of every residual block on the
    concatenated time and observation embeddings. Defaults are Diffusion Policy's: down_dims
    256-512-1024, kernel 5, time embedding 256 (about 69 M parameters on robomimic low-dim lift).
    """

    film = True

    def __init__(
        self,
        x_dim: int,
        cond_dim: int = 0,
        model_dim: int = 256,
        emb_dim: int = 256,
        dim_mult: Sequence[int] = (1, 2, 4),
        kernel_size: int = 5,
        attention: bool = False,
        time_embedding: str = "sinusoidal",
        time_scale: float = 1.0,
    ) -> None:
        super().__init__(x_dim, cond_dim, model_dim, emb_dim, dim_mult, kernel_size, attention, time_embedding, time_scale)
