"""Tiny configurations of every denoiser, shared by the network tests (widths of 8-16 keep them fast)."""

from __future__ import annotations

from dataclasses import dataclass, field

import torch

from dmzoo.nn import build_denoiser


@dataclass(frozen=True)
class Spec:
    name: str  # the paper's name, resolved through the registry
    kwargs: dict = field(default_factory=dict)
    x_shape: tuple[int, ...] = (4,)  # one sample, without the batch dimension
    cond_shape: tuple[int, ...] = (3,)  # one condition embedding, without the batch dimension
    label: str = ""  # test id when one architecture appears twice

    @property
    def id(self) -> str:
        return self.label or self.name

    def build(self, **overrides) -> torch.nn.Module:
        return build_denoiser(self.name, **{**self.kwargs, **overrides})

    def inputs(self, batch: int = 5, generator: torch.Generator | None = None):
        x = torch.randn(batch, *self.x_shape, generator=generator)
        t = torch.rand(batch, generator=generator)
        c = torch.randn(batch, *self.cond_shape, generator=generator)
        return x, t, c


SPECS = [
    Spec("DQL_MLP", dict(x_dim=4, cond_dim=3, time_dim=8, hidden_dim=16)),
    Spec("LNResnet", dict(x_dim=4, cond_dim=3, emb_dim=8, hidden_dim=16, n_blocks=2, dropout=0.1)),
    Spec("Pearce_MLP", dict(x_dim=4, cond_dim=6, emb_dim=8, hidden_dim=16), cond_shape=(2, 3)),
    Spec("SfBC_UNet", dict(x_dim=4, cond_dim=3, emb_dim=8, hidden_dims=(16, 8))),
    Spec("Janner_UNet1d", dict(x_dim=3, cond_dim=3, model_dim=8, emb_dim=8, dim_mult=(1, 2, 2)), x_shape=(8, 3)),
    Spec("Chi_UNet1d", dict(x_dim=3, cond_dim=3, model_dim=8, emb_dim=8, dim_mult=(1, 2, 2)), x_shape=(8, 3)),
    Spec("DiT1d", dict(x_dim=3, max_horizon=8, cond_dim=3, emb_dim=8, d_model=16, n_heads=2, depth=2), x_shape=(8, 3)),
    Spec(
        "DiT1d",
        dict(x_dim=3, max_horizon=8, cond_dim=3, n_cond_tokens=2, emb_dim=8, d_model=16, n_heads=2, depth=2),
        x_shape=(8, 3),
        cond_shape=(2, 3),
        label="DiT1d-tokens",
    ),
    Spec(
        "Pearce_Transformer",
        dict(x_dim=4, cond_dim=3, n_cond_tokens=2, emb_dim=8, token_dim=8, n_heads=2, n_layers=2),
        cond_shape=(2, 3),
    ),
    Spec(
        "Chi_Transformer",
        dict(x_dim=3, max_horizon=8, cond_dim=3, n_cond_tokens=2, d_model=16, n_heads=2, n_layers=2, p_drop_attn=0.1),
        x_shape=(8, 3),
        cond_shape=(2, 3),
    ),
]
IDS = [s.id for s in SPECS]


@torch.no_grad()
def perturb(module: torch.nn.Module, std: float = 0.2, seed: int = 0) -> torch.nn.Module:
    """Add noise to every parameter, so zero-initialised layers (adaLN-Zero gates, zero heads) no
    longer hide the rest of the network from gradient and conditioning checks."""
    g = torch.Generator().manual_seed(seed)
    for p in module.parameters():
        p.add_(torch.randn(p.shape, generator=g) * std)
    return module
