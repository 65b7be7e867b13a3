"""The calling conventions every network block follows, so any denoiser plugs into any diffusion family.

* A denoiser maps ``(x, t, condition)`` to a tensor shaped like ``x``. ``x`` is ``(batch, dim)`` or
  ``(batch, horizon, dim)``; ``t`` is a float tensor of shape ``(batch,)`` holding whatever time the
  diffusion family feeds its network (VP: continuous time in [0, 1] or the discrete level; EDM:
  ``c_noise = ln(sigma) / 4``; rectified flow: t in [0, 1]); ``condition`` is the embedding a
  :class:`ConditionEncoder` produced, or ``None``.
* A condition encoder maps a raw condition to that embedding. ``keep`` (a ``(batch,)`` bool tensor)
  replaces rows where it is False by the encoder's *null* embedding: the diffusion core draws ``keep``
  for condition dropout at training and passes all-False for the unconditional branch of
  classifier-free guidance, so both use exactly the same null path.
"""

from __future__ import annotations

import torch
from torch import nn


class Denoiser(nn.Module):
    """Base class of denoiser networks: ``forward(x, t, condition=None) -> tensor shaped like x``."""

    def forward(self, x: torch.Tensor, t: torch.Tensor, condition: torch.Tensor | None = None) -> torch.Tensor:
        raise NotImplementedError


class ConditionEncoder(nn.Module):
    """Base class of condition encoders with a null condition for classifier-free guidance.

    Subclasses implement :meth:`encode`. ``dropout`` is the probability with which the diffusion
    core replaces a condition by the null embedding during training. ``null`` is ``"learned"``
    (a trained vector) or ``"zeros"`` (an explicit all-zero embedding).
    """

    def __init__(self, embed_dim: int, dropout: float = 0.0, null: str = "learned") -> None:
        super().__init__()
        if not 0.0 <= dropout < 1.0:
            raise ValueError(f"condition dropout must be in [0, 1), got {dropout}")
        if null not in ("learned", "zeros"):
            raise ValueError(f"null must be 'learned' or 'zeros', got {null!r}")
        self.embed_dim = embed_dim
        self.dropout = float(dropout)
        if null == "learned":
            self.null_embedding = nn.Parameter(torch.zeros(embed_dim))
        else:
            self.register_buffer("null_embedding", torch.zeros(embed_dim), persistent=False)

    def encode(self, condition: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def forward(self, condition: torch.Tensor, keep: torch.Tensor | None = None) -> torch.Tensor:
        embedding = self.encode(condition)
        if keep is None:
            return embedding
        keep = keep.reshape(keep.shape[0], *([1] * (embedding.dim() - 1)))
        return torch.where(keep, embedding, self.null_embedding.to(embedding.dtype).expand_as(embedding))


class IdentityCondition(ConditionEncoder):
    """Passes a ``(batch, dim)`` condition through unchanged (the embedding is the condition)."""

    def __init__(self, dim: int, dropout: float = 0.0, null: str = "learned") -> None:
        super().__init__(dim, dropout, null)

    def encode(self, condition: torch.Tensor) -> torch.Tensor:
        if condition.shape[-1] != self.embed_dim:
            raise ValueError(f"IdentityCondition expects a condition of last dim {self.embed_dim}, got {tuple(condition.shape)}")
        return condition
