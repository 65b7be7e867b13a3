"""Small helpers every algorithm shares for option dictionaries and candidate picking."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import torch


def merged_options(defaults: Mapping[str, Any], given: Mapping[str, Any] | None, what: str) -> dict[str, Any]:
    """``defaults`` updated by ``given``; a key not in ``defaults`` is a ``ValueError`` (misspelt option)."""
    given = dict(given or {})
    unknown = sorted(set(given) - set(defaults))
    if unknown:
        raise ValueError(f"unknown {what} option(s) {unknown}; expected some of {sorted(defaults)}")
    return {**defaults, **given}


def sample_index(probs: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
    """One categorical draw per row of ``probs (B, N)``, on the CPU so a CPU generator can seed it."""
    gen = generator if generator is not None and generator.device.type == "cpu" else None
    return torch.multinomial(probs.cpu(), 1, generator=gen)[:, 0].to(probs.device)


def pick_rows(candidates: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """``candidates[b, idx[b]]`` for every row ``b`` of ``candidates (B, N, ...)``."""
    return candidates[torch.arange(candidates.shape[0], device=candidates.device), idx.to(candidates.device)]
