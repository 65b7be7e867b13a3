"""Trajectory segments for diffusion planners (Diffuser, Decision Diffuser, AdaptDiffuser, DiffuserLite).

A segment is ``horizon`` consecutive steps of one episode starting at any of its steps. Returns
follow the pipelines the CleanDiffuser paper re-implements: the reward of a step that ends in a
true terminal state gets ``terminal_penalty`` added (-100 for locomotion; truncation by a time
limit gets nothing), and the value target of a segment is the discounted return-to-go from its
first step to the end of the episode, ``V_t = sum_k gamma^k r'_{t+k}``. ``episode_return`` is the
undiscounted sum of the raw rewards of the whole episode.

Segments that run past the end of an episode are padded: ``"zero"`` (Diffuser's choice: padded
states and actions are 0, in whatever space the data is), ``"edge"`` (repeat the last row) or
``"none"`` (only segments that fit inside the episode). ``mask`` marks real steps.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from scipy.signal import lfilter

from dmzoo.data.windows import EpisodeData, gather_rows, select_episodes, unbatch, window_rows, window_starts

PADDING_MODES = ("zero", "edge", "none")


def discounted_returns(rewards: np.ndarray, episode_ends: np.ndarray, discount: float) -> np.ndarray:
    """Per-step discounted return-to-go ``G_t = r_t + gamma G_{t+1}``, restarting at every episode.

    Runs as a linear filter over each reversed episode (exact, and fast for 1M steps).
    """
    if not 0.0 <= discount <= 1.0:
        raise ValueError(f"discount must be in [0, 1], got {discount}")
    rewards = np.asarray(rewards, dtype=np.float64).reshape(-1)
    out = np.empty_like(rewards)
    start = 0
    for end in np.asarray(episode_ends, dtype=np.int64):
        out[start:end] = lfilter([1.0], [1.0, -discount], rewards[start:end][::-1])[::-1]
        start = int(end)
    return out


def penalised_rewards(data: EpisodeData, reward_key: str, terminal_key: str, terminal_penalty: float) -> np.ndarray:
    """Rewards with ``terminal_penalty`` added on steps flagged as true terminals."""
    rewards = np.asarray(data.arrays[reward_key], dtype=np.float64).reshape(-1).copy()
    if terminal_penalty and terminal_key in data.arrays:
        rewards[np.asarray(data.arrays[terminal_key]).reshape(-1).astype(bool)] += terminal_penalty
    return rewards


class TrajectoryDataset(torch.utils.data.Dataset):
    """Planner segments: ``obs``/``action`` ``(H, dim)``, ``value``, ``rtg`` ``(H,)``, ``episode_return``, ``mask``.

    ``keys`` are the batch names of per-step arrays to cut (mapped through ``key_map``);
    ``reward_key``/``terminal_key`` name the store keys used for returns (returns are skipped if
    the store has no rewards). ``discount`` is the value discount (0.99 for Diffuser's value
    guide and Decision Diffuser's returns; 0.997 in some configs).
    """

    def __init__(self, data: EpisodeData, *, horizon: int, keys: Sequence[str] = ("obs", "action"),
                 key_map: dict[str, str] | None = None, discount: float = 0.99, terminal_penalty: float = -100.0,
                 padding: str = "zero", reward_key: str = "reward", terminal_key: str = "terminal",
                 episodes: Sequence[int] | np.ndarray | None = None) -> None:
        if horizon < 1:
            raise ValueError(f"horizon must be >= 1, got {horizon}")
        if padding not in PADDING_MODES:
            raise ValueError(f"padding must be one of {PADDING_MODES}, got {padding!r}")
        self.data = data
        self.horizon = int(horizon)
        self.padding = padding
        self.keys = list(keys)
        self.key_map = dict(key_map or {})
        for name in self.keys:
            if self.key_map.get(name, name) not in data.arrays:
                raise KeyError(f"batch key {name!r} -> store key {self.key_map.get(name, name)!r} is not loaded; "
                               f"available: {sorted(data.arrays)}")
        self.episodes = select_episodes(data, episodes)
        pad_after = 0 if padding == "none" else self.horizon - 1
        local_ep, self.offsets = window_starts(data.episode_lengths[self.episodes], self.horizon, 0, pad_after)
        ep = self.episodes[local_ep]
        self.starts = data.episode_starts[ep]
        self.ends = data.episode_ends[ep]
        self.discount = float(discount)
        self.terminal_penalty = float(terminal_penalty)
        self.has_returns = reward_key in data.arrays
        if self.has_returns:
            rewards = penalised_rewards(data, reward_key, terminal_key, self.terminal_penalty)
            # float32 for the batch; computed in float64 so long episodes stay exact.
            self.rtg = discounted_returns(rewards, data.episode_ends, self.discount).astype(np.float32)
            raw = np.asarray(data.arrays[reward_key], dtype=np.float64).reshape(-1)
            per_episode = np.add.reduceat(raw, data.episode_starts) if raw.size else raw
            self.episode_returns = per_episode.astype(np.float32)
            self.step_episode = data.step_episode()

    def __len__(self) -> int:
        return int(self.offsets.shape[0])

    def __getitems__(self, indices: Sequence[int] | np.ndarray) -> dict[str, np.ndarray]:
        idx = np.asarray(indices, dtype=np.int64)
        rows, valid = window_rows(np.take(self.starts, idx), np.take(self.ends, idx), np.take(self.offsets, idx),
                                  self.horizon)
        batch: dict[str, np.ndarray] = {}
        for name in self.keys:
            values = gather_rows(self.data.arrays[self.key_map.get(name, name)], rows)
            if self.padding == "zero" and not valid.all():
                values[~valid] = 0  # values is a fresh gather, so zeroing in place is safe
            batch[name] = values
        batch["mask"] = valid
        if self.has_returns:
            first = rows[:, 0]
            batch["value"] = np.take(self.rtg, first)
            batch["rtg"] = np.where(valid, np.take(self.rtg, rows), np.float32(0.0))
            batch["episode_return"] = np.take(self.episode_returns, np.take(self.step_episode, first))
        return batch

    def __getitem__(self, index: int) -> dict[str, Any]:
        return unbatch(self.__getitems__([index]), 0)
