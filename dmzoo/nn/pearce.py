"""DiffusionBC's denoisers (Pearce et al. 2023): ``Pearce_MLP`` (MLPSieve) and ``Pearce_Transformer``.

``x`` is ``(batch, x_dim)`` or ``(batch, horizon, dim)`` with ``horizon * dim == x_dim``.
``Pearce_MLP`` takes a ``(batch, cond_dim)`` condition (a token condition is flattened, so an
observation history of ``To`` embeddings of size ``d`` gives ``cond_dim = To * d``).
``Pearce_Transformer`` takes ``n_cond_tokens`` condition tokens ``(batch, n_cond_tokens, cond_dim)``
(a ``(batch, cond_dim)`` condition is one token) and attends over ``[x, t, tokens...]``.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from .base import Denoiser
from .common import check_time, flat_sample, group_norm, token_condition, vector_condition
from .registry import DENOISERS
from .time_embedding import build_time_embedding

_SQRT2 = math.sqrt(2.0)


class _FCBlock(nn.Module):
    """Linear -> GroupNorm -> GELU. The source uses BatchNorm1d; GroupNorm keeps a sample's output
    independent of the rest of its batch and has no running statistics for EMA to get wrong."""

    def __init__(self, in_dim: int, out_dim: int) -> None:
        super().__init__()
        self.net = nn.Sequential(nn.Linear(in_dim, out_dim), group_norm(out_dim, 8), nn.GELU())

    def forward(self, h: torch.Tensor) -> torch.Tensor:
        return self.net(h)


@DENOISERS.register("Pearce_MLP", "MLPSieve")
class PearceMlp(Denoiser):
    """MLPSieve: a residual MLP that concatenates the raw inputs (``x`` and the scalar ``t``) to every
    hidden layer. Residual sums are scaled by 1/sqrt(2) as in the source.

    ``time_scale`` multiplies ``t`` both inside the embedding and where it is concatenated raw
    (DiffusionBC feeds t in [0, 1]; use ``time_scale=1/1000`` for discrete levels up to 1000).
    Defaults (embedding 128, hidden 512) are DiffusionBC's robomimic setting, about 0.82 M parameters.
    """

    def __init__(
        self,
        x_dim: int,
        cond_dim: int = 0,
        emb_dim: int = 128,
        hidden_dim: int = 512,
        time_embedding: str = "sinusoidal",
        time_scale: float = 1.0,
    ) -> None:
        super().__init__()
        self.x_dim, self.cond_dim, self.time_scale = x_dim, cond_dim, float(time_scale)
        self.time_embedding = build_time_embedding(time_embedding, emb_dim, scale=time_scale)
        self.x_embed = nn.Sequential(nn.Linear(x_dim, emb_dim), nn.LeakyReLU(), nn.Linear(emb_dim, emb_dim))
        self.fc1 = _FCBlock(2 * emb_dim + cond_dim, hidden_dim)
        self.fc2 = _FCBlock(hidden_dim + x_dim + 1, hidden_dim)
        self.fc3 = _FCBlock(hidden_dim + x_dim + 1, hidden_dim)
        self.out = nn.Linear(hidden_dim + x_dim + 1, x_dim)

    def forward(self, x: torch.Tensor, t: torch.Tensor, condition: torch.Tensor | None = None) -> torch.Tensor:
        flat, shape = flat_sample(x, self.x_dim, type(self).__name__)
        check_time(t, x.shape[0], type(self).__name__)
        parts = [self.x_embed(flat), self.time_embedding(t).to(flat.dtype)]
        cond = vector_condition(condition, self.cond_dim, x.shape[0], flat, type(self).__name__)
        if cond is not None:
            parts.append(cond)
        raw = torch.cat([flat, (self.time_scale * t)[:, None].to(flat.dtype)], dim=-1)
        h1 = self.fc1(torch.cat(parts, dim=-1))
        h2 = self.fc2(torch.cat([h1 / _SQRT2, raw], dim=-1)) + h1 / _SQRT2
        h3 = self.fc3(torch.cat([h2 / _SQRT2, raw], dim=-1)) + h2 / _SQRT2
        return self.out(torch.cat([h3, raw], dim=-1)).reshape(shape)


class _PearceAttentionBlock(nn.Module):
    """Pearce's encoder block: tokens of size ``token_dim`` are lifted to ``token_dim * n_heads`` for
    multi-head self-attention, projected back, and a 4x MLP follows; each residual sum is scaled by
    1/sqrt(2) and normalised. LayerNorm replaces the source's BatchNorm1d (batch-independent, EMA-safe).
    """

    def __init__(self, token_dim: int, n_heads: int) -> None:
        super().__init__()
        attn_dim = token_dim * n_heads
        self.qkv = nn.Linear(token_dim, 3 * attn_dim)
        self.attn = nn.MultiheadAttention(attn_dim, n_heads, batch_first=True)
        self.attn_out = nn.Linear(attn_dim, token_dim)
        self.norm1 = nn.LayerNorm(token_dim)
        self.ffn = nn.Sequential(nn.Linear(token_dim, 4 * token_dim), nn.GELU(), nn.Linear(4 * token_dim, token_dim))
        self.norm2 = nn.LayerNorm(token_dim)

    def forward(self, h: torch.Tensor) -> torch.Tensor:
        q, k, v = self.qkv(h).chunk(3, dim=-1)
        a = self.attn_out(self.attn(q, k, v, need_weights=False)[0])
        h = self.norm1(a / _SQRT2 + h / _SQRT2)
        return self.norm2(self.ffn(h) / _SQRT2 + h / _SQRT2)


@DENOISERS.register("Pearce_Transformer")
class PearceTransformer(Denoiser):
    """DiffusionBC's transformer: self-attention over one ``x`` token, one time token and the condition
    tokens, each with a learned position embedding; the flattened output tokens give the prediction.
    """

    def __init__(
        self,
        x_dim: int,
        cond_dim: int = 0,
        n_cond_tokens: int = 1,
        emb_dim: int = 128,
        token_dim: int = 64,
        n_heads: int = 16,
        n_layers: int = 4,
        time_embedding: str = "sinusoidal",
        time_scale: float = 1.0,
    ) -> None:
        super().__init__()
        if n_cond_tokens < 1:
            raise ValueError(f"n_cond_tokens must be >= 1, got {n_cond_tokens}")
        self.x_dim, self.cond_dim = x_dim, cond_dim
        self.n_cond_tokens = n_cond_tokens if cond_dim else 0
        n_tokens = 2 + self.n_cond_tokens
        self.time_embedding = build_time_embedding(time_embedding, emb_dim, scale=time_scale)
        self.x_embed = nn.Sequential(nn.Linear(x_dim, emb_dim), nn.LeakyReLU(), nn.Linear(emb_dim, emb_dim))
        self.x_token = nn.Linear(emb_dim, token_dim)
        self.t_token = nn.Linear(emb_dim, token_dim)
        self.cond_token = nn.Linear(cond_dim, token_dim) if cond_dim else None
        self.pos_emb = nn.Parameter(torch.randn(1, n_tokens, token_dim) * 0.02)
        self.blocks = nn.Sequential(*[_PearceAttentionBlock(token_dim, n_heads) for _ in range(n_layers)])
        self.out = nn.Linear(token_dim * n_tokens, x_dim)

    def forward(self, x: torch.Tensor, t: torch.Tensor, condition: torch.Tensor | None = None) -> torch.Tensor:
        name = type(self).__name__
        flat, shape = flat_sample(x, self.x_dim, name)
        check_time(t, x.shape[0], name)
        tokens = [self.x_token(self.x_embed(flat))[:, None], self.t_token(self.time_embedding(t).to(flat.dtype))[:, None]]
        cond = token_condition(condition, self.cond_dim, self.n_cond_tokens, x.shape[0], flat, name)
        if cond is not None:
            tokens.append(self.cond_token(cond))
        h = self.blocks(torch.cat(tokens, dim=1) + self.pos_emb)
        return self.out(h.flatten(1)).reshape(shape)
