"""Classifiers and value heads for classifier guidance: ``log p(y | x_t, t)``.

A :class:`Classifier` maps a noisy sample, its diffusion time and an optional condition embedding
to ``(batch, out_dim)`` outputs. The guidance code calls :meth:`Classifier.log_prob` and follows
its gradient in ``x``:

* ``out_dim == 1`` (a return / value regressor, as in Diffuser): the predicted value itself is
  the log-likelihood of "optimality", ``log p(O | x_t) = value`` up to a constant.
* ``out_dim > 1`` (a categorical classifier): ``log_softmax`` of the logits at ``target``.

:meth:`Classifier.loss` trains either kind on noisy samples (MSE or cross-entropy).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn

from .common import check_sequence, check_time, flat_sample, mlp, vector_condition
from .dit import DiTTrunk
from .registry import CLASSIFIERS
from .time_embedding import build_time_embedding
from .unet1d import Downsample1d, ResidualBlock1d, level_dims


class Classifier(nn.Module):
    """Base class: ``forward(x, t, condition=None) -> (batch, out_dim)``."""

    out_dim: int = 1

    def forward(self, x: torch.Tensor, t: torch.Tensor, condition: torch.Tensor | None = None) -> torch.Tensor:
        raise NotImplementedError

    def log_prob(
        self, x: torch.Tensor, t: torch.Tensor, condition: torch.Tensor | None = None, target: torch.Tensor | None = None
    ) -> torch.Tensor:
        """``log p(y | x_t, t)`` per sample, shape ``(batch,)`` (see the module docstring)."""
        out = self(x, t, condition)
        if self.out_dim == 1:
            return out[:, 0]
        if target is None:
            raise ValueError(f"{type(self).__name__} has {self.out_dim} classes; log_prob needs a (batch,) target class tensor")
        return out.log_softmax(dim=-1).gather(1, target.long()[:, None])[:, 0]

    def loss(
        self, x: torch.Tensor, t: torch.Tensor, y: torch.Tensor, condition: torch.Tensor | None = None
    ) -> torch.Tensor:
        """Training loss on noisy samples: MSE to the value ``y`` (``out_dim == 1``) or cross-entropy
        to the class ``y``."""
        out = self(x, t, condition)
        if self.out_dim == 1:
            return F.mse_loss(out[:, 0], y.reshape(out.shape[0]).to(out.dtype))
        return F.cross_entropy(out, y.long())


@CLASSIFIERS.register("MLP", "MLPClassifier")
class MLPClassifier(Classifier):
    """An MLP on ``[x (flattened), time embedding, condition]``."""

    def __init__(
        self,
        x_dim: int,
        out_dim: int = 1,
        cond_dim: int = 0,
        emb_dim: int = 64,
        hidden_dims: Sequence[int] = (256, 256),
        act: str = "mish",
        time_embedding: str = "sinusoidal",
        time_scale: float = 1.0,
    ) -> None:
        super().__init__()
        self.x_dim, self.out_dim, self.cond_dim = x_dim, out_dim, cond_dim
        self.time_embedding = build_time_embedding(time_embedding, emb_dim, scale=time_scale)
        self.net = mlp(x_dim + emb_dim + cond_dim, list(hidden_dims), out_dim, act=act)

    def forward(self, x: torch.Tensor, t: torch.Tensor, condition: torch.Tensor | None = None) -> torch.Tensor:
        name = type(self).__name__
        flat, _ = flat_sample(x, self.x_dim, name)
        check_time(t, x.shape[0], name)
        parts = [flat, self.time_embedding(t).to(flat.dtype)]
        cond = vector_condition(condition, self.cond_dim, x.shape[0], flat, name)
        if cond is not None:
            parts.append(cond)
        return self.net(torch.cat(parts, dim=-1))


@CLASSIFIERS.register("HalfJannerUNet1d", "Half_Janner_UNet1d")
class HalfJannerUNet1d(Classifier):
    """Diffuser's value function: the down half of ``Janner_UNet1d`` (every level halves the
    horizon), two narrowing middle blocks that halve it twice more, then an MLP head on the
    flattened features and the time embedding. Built for one ``horizon``.
    """

    def __init__(
        self,
        x_dim: int,
        horizon: int,
        out_dim: int = 1,
        cond_dim: int = 0,
        model_dim: int = 32,
        emb_dim: int = 32,
        dim_mult: Sequence[int] = (1, 2, 4, 8),
        kernel_size: int = 5,
        time_embedding: str = "sinusoidal",
        time_scale: float = 1.0,
    ) -> None:
        super().__init__()
        name = type(self).__name__
        widths = level_dims(model_dim, dim_mult, name)
        if horizon < 1:
            raise ValueError(f"{name} needs horizon >= 1, got {horizon}")
        if widths[-1] < 4:
            raise ValueError(f"{name} needs a deepest width >= 4 (it is divided by 4), got {widths[-1]}")
        self.x_dim, self.horizon, self.out_dim, self.cond_dim = x_dim, horizon, out_dim, cond_dim
        self.time_embedding = build_time_embedding(time_embedding, emb_dim, scale=time_scale)
        self.time_mlp = nn.Sequential(nn.Linear(emb_dim, 4 * emb_dim), nn.Mish(), nn.Linear(4 * emb_dim, emb_dim))
        self.cond_proj = nn.Linear(cond_dim, emb_dim) if cond_dim else None
        block_emb = 2 * emb_dim if cond_dim else emb_dim
        dims = [x_dim, *widths]
        self.downs = nn.ModuleList()
        length = horizon
        for d_in, d_out in zip(dims[:-1], dims[1:]):
            self.downs.append(nn.ModuleList([ResidualBlock1d(d_in, d_out, block_emb, kernel_size, False),
                                             ResidualBlock1d(d_out, d_out, block_emb, kernel_size, False),
                                             Downsample1d(d_out)]))
            length = (length + 1) // 2
        mid = widths[-1]
        self.mid1 = ResidualBlock1d(mid, mid // 2, block_emb, kernel_size, False)
        self.mid1_down = Downsample1d(mid // 2)
        self.mid2 = ResidualBlock1d(mid // 2, mid // 4, block_emb, kernel_size, False)
        self.mid2_down = Downsample1d(mid // 4)
        length = (length + 1) // 2
        length = (length + 1) // 2
        fc_dim = (mid // 4) * length
        self.head = nn.Sequential(nn.Linear(fc_dim + block_emb, fc_dim // 2 or 1), nn.Mish(), nn.Linear(fc_dim // 2 or 1, out_dim))

    def forward(self, x: torch.Tensor, t: torch.Tensor, condition: torch.Tensor | None = None) -> torch.Tensor:
        name = type(self).__name__
        check_sequence(x, self.x_dim, name)
        check_time(t, x.shape[0], name)
        if x.shape[1] != self.horizon:
            raise ValueError(f"{name} was built for horizon {self.horizon}, got horizon {x.shape[1]}")
        emb = self.time_mlp(self.time_embedding(t).to(x.dtype))
        cond = vector_condition(condition, self.cond_dim, x.shape[0], x, name)
        if cond is not None:
            emb = torch.cat([emb, self.cond_proj(cond)], dim=-1)
        h = x.transpose(1, 2)
        for block1, block2, down in self.downs:
            h = down(block2(block1(h, emb), emb))
        h = self.mid1_down(self.mid1(h, emb))
        h = self.mid2_down(self.mid2(h, emb))
        return self.head(torch.cat([h.flatten(1), emb], dim=-1))


@CLASSIFIERS.register("HalfDiT1d", "Half_DiT1d")
class HalfDiT1d(Classifier):
    """The encoder half of ``DiT1d`` (the adaLN-Zero blocks) with a head: an adaLN-modulated
    LayerNorm, mean over the horizon, and a two-layer MLP to ``out_dim``."""

    def __init__(
        self,
        x_dim: int,
        max_horizon: int,
        out_dim: int = 1,
        cond_dim: int = 0,
        emb_dim: int = 128,
        d_model: int = 384,
        n_heads: int = 6,
        depth: int = 6,
        dropout: float = 0.0,
        time_embedding: str = "fourier",
        time_scale: float = 1.0,
        n_cond_tokens: int = 0,
    ) -> None:
        super().__init__()
        self.out_dim = out_dim
        self.trunk = DiTTrunk(
            x_dim, max_horizon, cond_dim, emb_dim, d_model, n_heads, depth, dropout, time_embedding, time_scale, n_cond_tokens
        )
        self.norm = nn.LayerNorm(d_model, elementwise_affine=False, eps=1e-6)
        self.ada = nn.Sequential(nn.SiLU(), nn.Linear(d_model, 2 * d_model))
        self.head = nn.Sequential(nn.Linear(d_model, d_model), nn.SiLU(), nn.Linear(d_model, out_dim))

    def forward(self, x: torch.Tensor, t: torch.Tensor, condition: torch.Tensor | None = None) -> torch.Tensor:
        h, c = self.trunk(x, t, condition, type(self).__name__)
        shift, scale = self.ada(c).chunk(2, dim=-1)
        h = self.norm(h) * (1 + scale[:, None]) + shift[:, None]
        return self.head(h.mean(dim=1))
