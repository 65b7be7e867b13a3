"""Small pieces shared by the network files: activations by name, MLPs and input checks.

The checks turn shape mistakes (the most common error when swapping one block for another) into a
``ValueError`` that names the network, the shape it got and the shape it expected.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

ACTIVATIONS = {
    "relu": nn.ReLU,
    "mish": nn.Mish,
    "silu": nn.SiLU,
    "gelu": nn.GELU,
    "tanh": nn.Tanh,
    "leaky_relu": nn.LeakyReLU,
}


def activation(name: str) -> nn.Module:
    """An activation module by name (``relu``, ``mish``, ``silu``, ``gelu``, ``tanh``, ``leaky_relu``)."""
    if name not in ACTIVATIONS:
        raise ValueError(f"unknown activation {name!r}; expected one of {sorted(ACTIVATIONS)}")
    return ACTIVATIONS[name]()


def mlp(
    in_dim: int,
    hidden_dims: Sequence[int],
    out_dim: int,
    act: str = "mish",
    dropout: float = 0.0,
    layer_norm: bool = False,
) -> nn.Sequential:
    """``Linear -> [LayerNorm] -> act -> [Dropout]`` per hidden layer, then a final ``Linear``."""
    if in_dim <= 0 or out_dim <= 0 or any(h <= 0 for h in hidden_dims):
        raise ValueError(f"MLP sizes must be positive, got in={in_dim}, hidden={list(hidden_dims)}, out={out_dim}")
    layers: list[nn.Module] = []
    dim = in_dim
    for hidden in hidden_dims:
        layers.append(nn.Linear(dim, hidden))
        if layer_norm:
            layers.append(nn.LayerNorm(hidden))
        layers.append(activation(act))
        if dropout > 0:
            layers.append(nn.Dropout(dropout))
        dim = hidden
    layers.append(nn.Linear(dim, out_dim))
    return nn.Sequential(*layers)


def group_norm(channels: int, groups: int = 8) -> nn.GroupNorm:
    """GroupNorm with ``groups`` groups, or fewer when ``channels`` is not divisible (tiny test widths)."""
    while channels % groups:
        groups -= 1
    return nn.GroupNorm(groups, channels)


def vector_condition(
    condition: torch.Tensor | None, cond_dim: int, batch: int, like: torch.Tensor, owner: str
) -> torch.Tensor | None:
    """Check a ``(batch, cond_dim)`` condition; ``(batch, tokens, d)`` is flattened to ``tokens * d``.

    Returns ``None`` for an unconditional network and zeros when a conditional network gets ``None``
    (the same "no information" input the original implementations use).
    """
    if cond_dim == 0:
        if condition is not None:
            raise ValueError(f"{owner} was built without a condition (cond_dim=0) but got one of shape {tuple(condition.shape)}")
        return None
    if condition is None:
        return like.new_zeros(batch, cond_dim)
    if condition.dim() > 2:
        condition = condition.flatten(1)
    if condition.dim() != 2 or condition.shape != (batch, cond_dim):
        raise ValueError(f"{owner} expects a condition of shape ({batch}, {cond_dim}), got {tuple(condition.shape)}")
    return condition.to(like.dtype)


def token_condition(
    condition: torch.Tensor | None, cond_dim: int, n_tokens: int, batch: int, like: torch.Tensor, owner: str
) -> torch.Tensor | None:
    """Check a ``(batch, n_tokens, cond_dim)`` token condition; a ``(batch, cond_dim)`` one is one token."""
    if cond_dim == 0:
        if condition is not None:
            raise ValueError(f"{owner} was built without a condition (cond_dim=0) but got one of shape {tuple(condition.shape)}")
        return None
    if condition is None:
        return like.new_zeros(batch, n_tokens, cond_dim)
    if condition.dim() == 2:
        condition = condition[:, None, :]
    if condition.shape != (batch, n_tokens, cond_dim):
        raise ValueError(
            f"{owner} expects a condition of shape ({batch}, {n_tokens}, {cond_dim})"
            + (f" or ({batch}, {cond_dim})" if n_tokens == 1 else "")
            + f", got {tuple(condition.shape)}"
        )
    return condition.to(like.dtype)


def flat_sample(x: torch.Tensor, x_dim: int, owner: str) -> tuple[torch.Tensor, torch.Size]:
    """Flatten ``(batch, horizon, dim)`` to ``(batch, horizon * dim)`` for MLP denoisers.

    MLP denoisers treat one sample as a vector of ``x_dim`` numbers; returns the flat input and the
    original shape to restore the output with.
    """
    if x.dim() not in (2, 3):
        raise ValueError(f"{owner} expects x of shape (batch, dim) or (batch, horizon, dim), got {tuple(x.shape)}")
    flat = x.flatten(1)
    if flat.shape[1] != x_dim:
        raise ValueError(f"{owner} was built for samples of {x_dim} numbers, got x of shape {tuple(x.shape)}")
    return flat, x.shape


def check_sequence(x: torch.Tensor, x_dim: int, owner: str) -> None:
    """Check a ``(batch, horizon, x_dim)`` input of a sequence denoiser."""
    if x.dim() != 3 or x.shape[-1] != x_dim:
        raise ValueError(f"{owner} expects x of shape (batch, horizon, {x_dim}), got {tuple(x.shape)}")


def check_time(t: torch.Tensor, batch: int, owner: str) -> None:
    """Check that ``t`` holds one time per sample."""
    if t.shape != (batch,):
        raise ValueError(f"{owner} expects t of shape ({batch},), got {tuple(t.shape)}")
