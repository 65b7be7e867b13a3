"""Data-card statistics: what a store holds, computed from its arrays (converters, ``dmzoo data info``)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

# Per-key statistics are limited to low-dimensional keys; image statistics mean little.
_MAX_STAT_DIMS = 512


def statistics_card(data: Mapping[str, Any], lengths: Any, source_format: str | None = None) -> dict[str, Any]:
    """Counts, episode lengths, returns and termination counts of concatenated episode arrays."""
    lengths = np.asarray(lengths, dtype=np.int64)
    card: dict[str, Any] = {"episodes": int(lengths.size), "steps": int(lengths.sum()),
                            "episode_length_mean": float(lengths.mean()), "episode_length_min": int(lengths.min()),
                            "episode_length_max": int(lengths.max())}
    if source_format:
        card["source_format"] = source_format
    if "reward" in data:
        starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
        returns = np.add.reduceat(np.asarray(data["reward"], dtype=np.float64).reshape(-1), starts)
        card.update(return_mean=float(returns.mean()), return_std=float(returns.std()),
                    return_min=float(returns.min()), return_max=float(returns.max()))
    for key, name in (("terminal", "terminal_episodes"), ("truncated", "truncated_episodes")):
        if key in data:
            card[name] = int(np.asarray(data[key]).sum())
    if "info/success" in data:
        ends = np.cumsum(lengths)
        starts = ends - lengths
        success = np.asarray(data["info/success"]).reshape(lengths.sum(), -1).any(axis=1)
        card["success_rate"] = float(np.mean([success[s:e].any() for s, e in zip(starts, ends)]))
    return card


def key_statistics(array: np.ndarray) -> dict[str, Any]:
    """mean / std / min / max over steps of one key (per dimension, for up to 512 dims)."""
    flat = np.asarray(array).reshape(array.shape[0], -1)
    if flat.shape[1] > _MAX_STAT_DIMS or flat.shape[0] == 0:
        return {}
    values = flat.astype(np.float64)
    return {"mean": values.mean(0).tolist(), "std": values.std(0).tolist(),
            "min": values.min(0).tolist(), "max": values.max(0).tolist()}
