"""Data-card statistics: what a store holds, computed from its arrays (converters, ``dmzoo data info``)."""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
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


def jsonable(value: Any) -> Any:
    """Convert numpy scalars/arrays and tuples inside ``value`` into plain JSON types."""
    if isinstance(value, Mapping):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist())
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.floating):
        return float(value)
    if isinstance(value, Path):
        return str(value)
    return value


def render_card_markdown(name: str, attrs: Mapping[str, Any], card: Mapping[str, Any]) -> str:
    """A short human-readable data card: provenance first, then the card's fields."""
    lines = [f"# Dataset card: {name}", ""]
    for key in ("source", "env_id", "command", "created", "num_episodes", "num_steps"):
        if key in attrs:
            lines.append(f"- **{key}**: {attrs[key]}")
    if attrs.get("keys"):
        lines += ["", "## Keys", "", "| key | per-step shape | dtype |", "|---|---|---|"]
        for k, spec in sorted(attrs["keys"].items()):
            lines.append(f"| {k} | {tuple(spec['shape'])} | {spec['dtype']} |")
    if card:
        lines += ["", "## Card", "", "```json", json.dumps(card, indent=2, sort_keys=True), "```"]
    if attrs.get("checksum"):
        lines += ["", f"checksum (sha256 of decoded arrays): `{attrs['checksum']['total']}`"]
    return "\n".join(lines) + "\n"
