"""Condition encoders for vectors: MLP, observation history and a Fourier embedding of a scalar.

All subclass :class:`~dmzoo.nn.base.ConditionEncoder`, so condition dropout at training and the
unconditional branch of classifier-free guidance share one null path (``forward(c, keep)``).
Image encoders live in :mod:`dmzoo.nn.vision`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import nn

from .base import ConditionEncoder, IdentityCondition
from .common import mlp
from .registry import CONDITION_ENCODERS

CONDITION_ENCODERS.register("identity")(IdentityCondition)


@CONDITION_ENCODERS.register("mlp")
class MLPCondition(ConditionEncoder):
    """An MLP on the last dimension: ``(batch, in_dim) -> (batch, embed_dim)``; token inputs
    ``(batch, tokens, in_dim)`` give ``(batch, tokens, embed_dim)``."""

    def __init__(
        self,
        in_dim: int,
        embed_dim: int,
        hidden_dims: Sequence[int] = (256,),
        act: str = "mish",
        dropout: float = 0.0,
        null: str = "learned",
    ) -> None:
        super().__init__(embed_dim, dropout, null)
        self.in_dim = in_dim
        self.net = mlp(in_dim, list(hidden_dims), embed_dim, act=act)

    def encode(self, condition: torch.Tensor) -> torch.Tensor:
        if condition.shape[-1] != self.in_dim or condition.dim() not in (2, 3):
            raise ValueError(f"MLPCondition expects (batch, [tokens,] {self.in_dim}), got {tuple(condition.shape)}")
        return self.net(condition.float())


@CONDITION_ENCODERS.register("obs_history")
class ObsHistoryCondition(ConditionEncoder):
    """Encodes the last ``obs_steps`` observations ``(batch, obs_steps, obs_dim)``.

    * ``flatten=True``: the history is flattened to ``obs_steps * obs_dim`` numbers, then (when
      ``embed_dim`` is given) an MLP maps it to ``embed_dim``; output ``(batch, embed_dim)``, for
      the U-Nets, DiT and MLP denoisers. Without ``embed_dim`` the flat history is the embedding.
    * ``flatten=False``: each step is embedded separately (an MLP, when ``embed_dim`` is given);
      output ``(batch, obs_steps, embed_dim)`` tokens, for ``Chi_Transformer`` and
      ``Pearce_Transformer``.
    """

    def __init__(
        self,
        obs_dim: int,
        obs_steps: int,
        embed_dim: int | None = None,
        hidden_dims: Sequence[int] = (),
        flatten: bool = True,
        act: str = "mish",
        dropout: float = 0.0,
        null: str = "learned",
    ) -> None:
        in_dim = obs_steps * obs_dim if flatten else obs_dim
        if obs_dim < 1 or obs_steps < 1:
            raise ValueError(f"ObsHistoryCondition needs obs_dim >= 1 and obs_steps >= 1, got {obs_dim} and {obs_steps}")
        super().__init__(embed_dim or in_dim, dropout, null)
        self.obs_dim, self.obs_steps, self.flatten = obs_dim, obs_steps, flatten
        self.net = mlp(in_dim, list(hidden_dims), embed_dim, act=act) if embed_dim else nn.Identity()

    def encode(self, condition: torch.Tensor) -> torch.Tensor:
        if condition.dim() == 2 and self.obs_steps == 1:
            condition = condition[:, None]
        if condition.dim() != 3 or condition.shape[1:] != (self.obs_steps, self.obs_dim):
            raise ValueError(
                f"ObsHistoryCondition expects (batch, {self.obs_steps}, {self.obs_dim}), got {tuple(condition.shape)}"
            )
        condition = condition.float()
        return self.net(condition.flatten(1) if self.flatten else condition)


@CONDITION_ENCODERS.register("fourier_scalar", "return")
class FourierScalarCondition(ConditionEncoder):
    """Embeds a scalar (a return for Decision Diffuser, a value, a goal distance) with Fourier
    features ``[cos(2 pi w y), sin(2 pi w y)]``, ``w ~ N(0, std^2)`` fixed, followed by an MLP.

    Input ``(batch,)`` or ``(batch, 1)``; output ``(batch, embed_dim)``.
    """

    def __init__(
        self,
        embed_dim: int,
        n_features: int = 64,
        std: float = 1.0,
        hidden_dims: Sequence[int] = (256,),
        act: str = "mish",
        dropout: float = 0.0,
        null: str = "learned",
        seed: int = 0,
    ) -> None:
        super().__init__(embed_dim, dropout, null)
        if n_features < 2 or n_features % 2:
            raise ValueError(f"n_features must be an even number >= 2, got {n_features}")
        generator = torch.Generator().manual_seed(seed)
        self.register_buffer("freqs", torch.randn(n_features // 2, generator=generator) * std)
        self.net = mlp(n_features, list(hidden_dims), embed_dim, act=act)

    def encode(self, condition: torch.Tensor) -> torch.Tensor:
        if condition.dim() == 2 and condition.shape[1] == 1:
            condition = condition[:, 0]
        if condition.dim() != 1:
            raise ValueError(f"FourierScalarCondition expects (batch,) or (batch, 1), got {tuple(condition.shape)}")
        args = 2 * math.pi * condition.float()[:, None] * self.freqs[None]
        return self.net(torch.cat([torch.cos(args), torch.sin(args)], dim=-1))
