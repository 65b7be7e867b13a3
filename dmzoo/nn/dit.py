"""``DiT1d``: a diffusion transformer over the horizon with adaLN-Zero conditioning (AlignDiff / DD).

``x`` is ``(batch, horizon, x_dim)`` with ``horizon <= max_horizon`` (the learned position
embedding is built for ``max_horizon`` steps and sliced). The time embedding and a
``(batch, cond_dim)`` condition are projected to ``d_model`` and summed into one vector that sets
the shift / scale / gate of every block (adaptive LayerNorm). The gates and the output head start
at zero ("Zero"), so an untrained network predicts 0 and each block starts as the identity.

Token conditions: with ``n_cond_tokens > 0`` the condition is ``(batch, n_cond_tokens, cond_dim)``
(e.g. one token per observation step or image view). Every block then also cross-attends to the
projected tokens (zero-initialised output, so the identity start is kept), and their mean feeds the
adaLN vector.
"""

from __future__ import annotations


import torch
from torch import nn

from .base import Denoiser
from .common import check_sequence, check_time, token_condition, vector_condition
from .registry import DENOISERS
from .time_embedding import SinusoidalEmbedding, build_time_embedding


def _modulate(h: torch.Tensor, shift: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
    return h * (1 + scale[:, None]) + shift[:, None]


class DiTBlock(nn.Module):
    """Self-attention and MLP, each pre-normalised by a LayerNorm whose shift / scale and whose
    residual gate come from the conditioning vector."""

    def __init__(self, d_model: int, n_heads: int, dropout: float = 0.0, cross_attention: bool = False) -> None:
        super().__init__()
        if d_model % n_heads:
            raise ValueError(f"d_model ({d_model}) must be divisible by n_heads ({n_heads})")
        self.norm1 = nn.LayerNorm(d_model, elementwise_affine=False, eps=1e-6)
        self.attn = nn.MultiheadAttention(d_model, n_heads, dropout=dropout, batch_first=True)
        self.cross_norm = nn.LayerNorm(d_model, eps=1e-6) if cross_attention else None
        self.cross_attn = nn.MultiheadAttention(d_model, n_heads, dropout=dropout, batch_first=True) if cross_attention else None
        if self.cross_attn is not None:
            nn.init.zeros_(self.cross_attn.out_proj.weight)
            nn.init.zeros_(self.cross_attn.out_proj.bias)
        self.norm2 = nn.LayerNorm(d_model, elementwise_affine=False, eps=1e-6)
        self.mlp = nn.Sequential(
            nn.Linear(d_model, 4 * d_model), nn.GELU(approximate="tanh"), nn.Dropout(dropout), nn.Linear(4 * d_model, d_model)
        )
        self.ada = nn.Sequential(nn.SiLU(), nn.Linear(d_model, 6 * d_model))
        nn.init.zeros_(self.ada[-1].weight)
        nn.init.zeros_(self.ada[-1].bias)

    def forward(self, h: torch.Tensor, c: torch.Tensor, memory: torch.Tensor | None = None) -> torch.Tensor:
        shift1, scale1, gate1, shift2, scale2, gate2 = self.ada(c).chunk(6, dim=-1)
        a = _modulate(self.norm1(h), shift1, scale1)
        h = h + gate1[:, None] * self.attn(a, a, a, need_weights=False)[0]
        if self.cross_attn is not None and memory is not None:
            q = self.cross_norm(h)
            h = h + self.cross_attn(q, memory, memory, need_weights=False)[0]
        return h + gate2[:, None] * self.mlp(_modulate(self.norm2(h), shift2, scale2))


class DiTFinalLayer(nn.Module):
    """adaLN-modulated LayerNorm and a zero-initialised linear head."""

    def __init__(self, d_model: int, out_dim: int) -> None:
        super().__init__()
        self.norm = nn.LayerNorm(d_model, elementwise_affine=False, eps=1e-6)
        self.ada = nn.Sequential(nn.SiLU(), nn.Linear(d_model, 2 * d_model))
        self.head = nn.Linear(d_model, out_dim)
        for layer in (self.ada[-1], self.head):
            nn.init.zeros_(layer.weight)
            nn.init.zeros_(layer.bias)

    def forward(self, h: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
        shift, scale = self.ada(c).chunk(2, dim=-1)
        return self.head(_modulate(self.norm(h), shift, scale))


class DiTTrunk(nn.Module):
    """Input projection, position embedding, conditioning vector and the DiT blocks (shared by
    ``DiT1d`` and the half-DiT classifier)."""

    def __init__(
        self,
        x_dim: int,
        max_horizon: int,
        cond_dim: int,
        emb_dim: int,
        d_model: int,
        n_heads: int,
        depth: int,
        dropout: float,
        time_embedding: str,
        time_scale: float,
        n_cond_tokens: int = 0,
    ) -> None:
        super().__init__()
        if max_horizon < 1 or depth < 1:
            raise ValueError(f"DiT needs max_horizon >= 1 and depth >= 1, got {max_horizon} and {depth}")
        if n_cond_tokens < 0 or (n_cond_tokens and not cond_dim):
            raise ValueError(f"n_cond_tokens must be >= 0 and needs cond_dim > 0, got {n_cond_tokens} with cond_dim {cond_dim}")
        self.x_dim, self.cond_dim, self.max_horizon = x_dim, cond_dim, max_horizon
        self.n_cond_tokens = n_cond_tokens
        self.time_embedding = build_time_embedding(time_embedding, emb_dim, scale=time_scale)
        self.x_proj = nn.Linear(x_dim, d_model)
        self.t_proj = nn.Sequential(nn.Linear(emb_dim, d_model), nn.SiLU(), nn.Linear(d_model, d_model))
        self.cond_proj = nn.Sequential(nn.Linear(cond_dim, d_model), nn.LayerNorm(d_model)) if cond_dim else None
        # Sinusoidal initialisation, then trained (as in AlignDiff's DiT1d).
        positions = SinusoidalEmbedding(d_model)(torch.arange(max_horizon, dtype=torch.float32))
        self.pos_emb = nn.Parameter(positions[None])
        if n_cond_tokens:
            self.memory_proj = nn.Sequential(nn.Linear(cond_dim, d_model), nn.LayerNorm(d_model))
            self.memory_pos = nn.Parameter(torch.randn(1, n_cond_tokens, d_model) * 0.02)
        self.blocks = nn.ModuleList([DiTBlock(d_model, n_heads, dropout, cross_attention=n_cond_tokens > 0) for _ in range(depth)])
        for layer in (self.t_proj[0], self.t_proj[2]):
            nn.init.normal_(layer.weight, std=0.02)

    def forward(self, x: torch.Tensor, t: torch.Tensor, condition: torch.Tensor | None, owner: str) -> tuple[torch.Tensor, torch.Tensor]:
        check_sequence(x, self.x_dim, owner)
        check_time(t, x.shape[0], owner)
        if x.shape[1] > self.max_horizon:
            raise ValueError(f"{owner} was built for horizons up to {self.max_horizon}, got horizon {x.shape[1]}")
        c = self.t_proj(self.time_embedding(t).to(x.dtype))
        memory = None
        if self.n_cond_tokens:
            tokens = token_condition(condition, self.cond_dim, self.n_cond_tokens, x.shape[0], x, owner)
            c = c + self.cond_proj(tokens.mean(dim=1))
            memory = self.memory_proj(tokens) + self.memory_pos
        else:
            cond = vector_condition(condition, self.cond_dim, x.shape[0], x, owner)
            if cond is not None:
                c = c + self.cond_proj(cond)
        h = self.x_proj(x) + self.pos_emb[:, : x.shape[1]]
        for block in self.blocks:
            h = block(h, c, memory)
        return h, c


@DENOISERS.register("DiT1d", "DiT")
class DiT1d(Denoiser):
    """Temporal DiT with adaLN-Zero. Defaults follow DiT-S (``d_model=384``, 6 heads, depth 12);
    the paper's settings are d_model 384 / 12 heads / depth 6 for Diffusion Policy (16.6 M
    parameters) and d_model 320 / 10 heads / depth 2 for Decision Diffuser (about 4 M).
    """

    def __init__(
        self,
        x_dim: int,
        max_horizon: int,
        cond_dim: int = 0,
        emb_dim: int = 128,
        d_model: int = 384,
        n_heads: int = 6,
        depth: int = 12,
        dropout: float = 0.0,
        time_embedding: str = "fourier",
        time_scale: float = 1.0,
        n_cond_tokens: int = 0,
    ) -> None:
        super().__init__()
        self.trunk = DiTTrunk(
            x_dim, max_horizon, cond_dim, emb_dim, d_model, n_heads, depth, dropout, time_embedding, time_scale, n_cond_tokens
        )
        self.final = DiTFinalLayer(d_model, x_dim)

    def forward(self, x: torch.Tensor, t: torch.Tensor, condition: torch.Tensor | None = None) -> torch.Tensor:
        h, c = self.trunk(x, t, condition, type(self).__name__)
        return self.final(h, c)
