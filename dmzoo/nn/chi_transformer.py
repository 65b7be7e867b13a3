"""``Chi_Transformer``: Diffusion Policy's time-series diffusion transformer (a decoder over actions).

The action tokens ``x`` ``(batch, horizon, x_dim)`` are decoded with causal self-attention
(step i sees steps <= i) and cross-attention to a memory of ``1 + n_cond_tokens`` tokens: the
diffusion time, then one token per observation step. The memory mask lets action step i see the
time token and observation steps 0..i: Diffusion Policy's rule ``i >= s - 1`` for memory token s
(token 0 is time, token s >= 1 is observation step s - 1). ``causal=False`` drops both masks.

The condition is ``(batch, n_cond_tokens, cond_dim)`` (e.g. an observation history encoder with
``flatten=False``); a ``(batch, cond_dim)`` condition is one token.
"""

from __future__ import annotations

import torch
from torch import nn

from .base import Denoiser
from .common import check_sequence, check_time, token_condition
from .registry import DENOISERS
from .time_embedding import build_time_embedding


def _boolean_to_additive(allowed: torch.Tensor) -> torch.Tensor:
    """PyTorch float attention mask: 0 where attending is allowed, -inf where it is not."""
    return torch.zeros(allowed.shape).masked_fill(~allowed, float("-inf"))


@DENOISERS.register("Chi_Transformer", "Chi_TFM")
class ChiTransformer(Denoiser):
    """Transformer decoder with Diffusion Policy's causal and memory masks.

    Defaults are Diffusion Policy's robomimic setting (d_model 256, 4 heads, 8 layers, attention
    dropout 0.3, an MLP memory encoder when ``n_cond_layers == 0``).
    """

    def __init__(
        self,
        x_dim: int,
        max_horizon: int,
        cond_dim: int = 0,
        n_cond_tokens: int = 1,
        d_model: int = 256,
        n_heads: int = 4,
        n_layers: int = 8,
        p_drop_emb: float = 0.0,
        p_drop_attn: float = 0.3,
        causal: bool = True,
        n_cond_layers: int = 0,
        time_embedding: str = "sinusoidal",
        time_scale: float = 1.0,
    ) -> None:
        super().__init__()
        if max_horizon < 1 or n_cond_tokens < 1:
            raise ValueError(f"ChiTransformer needs max_horizon >= 1 and n_cond_tokens >= 1, got {max_horizon} and {n_cond_tokens}")
        self.x_dim, self.cond_dim, self.max_horizon = x_dim, cond_dim, max_horizon
        self.n_cond_tokens = n_cond_tokens if cond_dim else 0
        n_memory = 1 + self.n_cond_tokens
        self.time_embedding = build_time_embedding(time_embedding, d_model, scale=time_scale)
        self.x_emb = nn.Linear(x_dim, d_model)
        self.pos_emb = nn.Parameter(torch.zeros(1, max_horizon, d_model))
        self.cond_emb = nn.Linear(cond_dim, d_model) if cond_dim else None
        self.cond_pos_emb = nn.Parameter(torch.zeros(1, n_memory, d_model))
        self.drop = nn.Dropout(p_drop_emb)
        if n_cond_layers > 0:
            layer = nn.TransformerEncoderLayer(d_model, n_heads, 4 * d_model, p_drop_attn, activation="gelu", batch_first=True, norm_first=True)
            self.encoder: nn.Module = nn.TransformerEncoder(layer, n_cond_layers, enable_nested_tensor=False)
        else:
            self.encoder = nn.Sequential(nn.Linear(d_model, 4 * d_model), nn.Mish(), nn.Linear(4 * d_model, d_model))
        layer = nn.TransformerDecoderLayer(d_model, n_heads, 4 * d_model, p_drop_attn, activation="gelu", batch_first=True, norm_first=True)
        self.decoder = nn.TransformerDecoder(layer, n_layers)
        steps = torch.arange(max_horizon)
        self.causal = causal
        # Masks are derived from the constructor arguments, so they are not saved in checkpoints.
        self.register_buffer("tgt_mask", _boolean_to_additive(steps[None, :] <= steps[:, None]), persistent=False)
        memory_index = torch.arange(n_memory)
        self.register_buffer(
            "memory_mask", _boolean_to_additive(steps[:, None] >= memory_index[None, :] - 1), persistent=False
        )
        self.ln_f = nn.LayerNorm(d_model)
        self.head = nn.Linear(d_model, x_dim)
        self.apply(self._init_weights)
        nn.init.normal_(self.pos_emb, std=0.02)
        nn.init.normal_(self.cond_pos_emb, std=0.02)

    @staticmethod
    def _init_weights(module: nn.Module) -> None:
        # GPT-style initialisation, as in Diffusion Policy.
        if isinstance(module, nn.Linear):
            nn.init.normal_(module.weight, std=0.02)
            if module.bias is not None:
                nn.init.zeros_(module.bias)
        elif isinstance(module, nn.MultiheadAttention):
            nn.init.normal_(module.in_proj_weight, std=0.02)
            nn.init.zeros_(module.in_proj_bias)

    def forward(self, x: torch.Tensor, t: torch.Tensor, condition: torch.Tensor | None = None) -> torch.Tensor:
        name = type(self).__name__
        check_sequence(x, self.x_dim, name)
        check_time(t, x.shape[0], name)
        horizon = x.shape[1]
        if horizon > self.max_horizon:
            raise ValueError(f"{name} was built for horizons up to {self.max_horizon}, got horizon {horizon}")
        memory = [self.time_embedding(t).to(x.dtype)[:, None]]
        cond = token_condition(condition, self.cond_dim, self.n_cond_tokens, x.shape[0], x, name)
        if cond is not None:
            memory.append(self.cond_emb(cond))
        memory = self.encoder(self.drop(torch.cat(memory, dim=1) + self.cond_pos_emb))
        h = self.drop(self.x_emb(x) + self.pos_emb[:, :horizon])
        h = self.decoder(
            h,
            memory,
            tgt_mask=self.tgt_mask[:horizon, :horizon].to(h.dtype) if self.causal else None,
            memory_mask=self.memory_mask[:horizon].to(h.dtype) if self.causal else None,
        )
        return self.head(self.ln_f(h))
