"""The optimiser the automatically optimised algorithms share: AdamW with linear warm-up, then cosine or constant."""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from typing import Any

import torch

SCHEDULES = ("cosine", "constant")


def adamw_warmup_cosine(parameters: Iterable[torch.nn.Parameter], options: Mapping[str, Any]) -> dict[str, Any]:
    """Lightning's ``configure_optimizers`` result for ``options`` (``lr``, ``weight_decay``, ``betas``,
    ``warmup_steps``, ``schedule``, ``total_steps``): ``warmup_steps`` of linear warm-up, then a
    cosine to zero at ``total_steps`` or a constant rate, stepped once per optimizer step."""
    warmup, total, kind = int(options["warmup_steps"]), max(int(options["total_steps"]), 1), options["schedule"]
    if kind not in SCHEDULES:
        raise ValueError(f"optimizer.schedule must be one of {SCHEDULES}, got {kind!r}")
    opt = torch.optim.AdamW(parameters, lr=float(options["lr"]), weight_decay=float(options["weight_decay"]),
                            betas=tuple(float(b) for b in options["betas"]))

    def factor(step: int) -> float:
        if step < warmup:
            return (step + 1) / warmup
        if kind == "constant":
            return 1.0
        progress = min((step - warmup) / max(total - warmup, 1), 1.0)
        return 0.5 * (1.0 + math.cos(math.pi * progress))

    sched = torch.optim.lr_scheduler.LambdaLR(opt, factor)
    return {"optimizer": opt, "lr_scheduler": {"scheduler": sched, "interval": "step"}}
