"""Episode metrics as a torchmetrics ``Metric``, so a DDP evaluation reduces across ranks.

Each rank evaluates a disjoint share of the episodes and adds one row per episode; ``compute()``
gathers the rows of every rank (``dist_reduce_fx="cat"``), sorts them by episode index and
summarises them in float64. Sorting first makes the summary independent of how the episodes were
split over ranks or parallel envs, so a 2-process run reports exactly what one process reports.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from torchmetrics import Metric

from dmzoo.envs.scores import EpisodeRecord
from dmzoo.envs.stats import summarize_scores

# columns of one episode row
COLUMNS = ("episode", "seed", "score", "return", "length", "success", "terminated", "truncated")


def record_row(record: EpisodeRecord) -> list[float]:
    """The float64 row of one episode (episode indices and 32-bit seeds are exact in float64)."""
    return [
        float(record.episode), float(record.seed), float(record.score), float(record.episode_return),
        float(record.length), float(record.success), float(record.terminated), float(record.truncated),
    ]


class EpisodeMetrics(Metric):
    """Accumulates per-episode rows and decision latency; ``compute()`` returns the summary dict."""

    full_state_update = False
    higher_is_better = True

    def __init__(self, confidence: float = 0.95, sync_on_compute: bool = True) -> None:
        # sync_on_compute=False keeps a rank's summary local (an evaluation not split over ranks)
        super().__init__(sync_on_compute=sync_on_compute)
        if not 0.0 < confidence < 1.0:
            raise ValueError(f"confidence must be in (0, 1), got {confidence!r}")
        self.confidence = confidence
        self.add_state("rows", default=[], dist_reduce_fx="cat")
        self.add_state("latency_ms_sum", default=torch.tensor(0.0, dtype=torch.float64), dist_reduce_fx="sum")
        self.add_state("act_calls", default=torch.tensor(0.0, dtype=torch.float64), dist_reduce_fx="sum")

    def update(self, records: Sequence[EpisodeRecord], latency_ms_sum: float = 0.0, act_calls: int = 0) -> None:
        """Add finished episodes and the time (ms) spent in ``act_calls`` calls of ``act``."""
        rows = torch.tensor([record_row(r) for r in records], dtype=torch.float64, device=self.latency_ms_sum.device)
        self.rows.append(rows.reshape(-1, len(COLUMNS)))
        self.latency_ms_sum += float(latency_ms_sum)
        self.act_calls += float(act_calls)

    def compute(self) -> dict[str, float]:
        rows = self.rows
        if isinstance(rows, list):
            rows = torch.cat(rows) if rows else torch.zeros(0, len(COLUMNS), dtype=torch.float64)
        table = rows.detach().to("cpu", torch.float64).numpy().reshape(-1, len(COLUMNS))
        if table.shape[0] == 0:
            raise ValueError("EpisodeMetrics has no finished episodes to summarise")
        table = table[np.argsort(table[:, 0], kind="stable")]
        if len(np.unique(table[:, 0])) != table.shape[0]:
            raise RuntimeError("an episode index was recorded twice; the evaluation double counted an episode")
        col = {name: table[:, i] for i, name in enumerate(COLUMNS)}
        stats = summarize_scores(col["score"], self.confidence)
        calls = float(self.act_calls)
        return {
            "score": stats["mean"],
            "score_std": stats["std"],
            "score_stderr": stats["stderr"],
            "score_ci_low": stats["ci_low"],
            "score_ci_high": stats["ci_high"],
            "success_rate": float(col["success"].mean()),
            "return_mean": float(col["return"].mean()),
            "length_mean": float(col["length"].mean()),
            "terminated_rate": float(col["terminated"].mean()),
            "truncated_rate": float(col["truncated"].mean()),
            "episodes": float(table.shape[0]),
            "latency_ms": float(self.latency_ms_sum) / calls if calls > 0 else float("nan"),
            "act_calls": calls,
        }
