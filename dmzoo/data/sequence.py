"""Sequence windows for diffusion policies: ``To`` observations and a horizon of ``H`` actions.

A sample at time t (as in Diffusion Policy) is the window of rows ``t - To + 1 .. t - To + H``:
its first ``To`` rows are the observation history ending at s_t, and all ``H`` rows are the
actions to predict (the policy executes ``Ta`` of them from index ``To - 1``). Padding is
``pad_before = To - 1`` and ``pad_after = Ta - 1`` rows of edge values, so every step of every
episode starts a window and the last executed action block may run past the end. Windows never
cross episodes.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import torch

from dmzoo.data.windows import EpisodeData, gather_rows, select_episodes, unbatch, window_rows, window_starts


class SequenceDataset(torch.utils.data.Dataset):
    """Windows of ``horizon`` rows; obs-like keys are cut to their first ``obs_horizon`` rows.

    ``key_map`` maps batch names to store keys (e.g. ``{"obs": "state"}`` for diffusion_policy
    PushT files); names not in it are store keys themselves. ``obs_keys`` are the names cut to
    ``obs_horizon`` rows, ``action_keys`` keep all ``horizon`` rows. ``__getitems__`` returns a
    whole batch as a dict of ``(B, rows, ...)`` arrays (use :func:`batched_collate`).
    """

    def __init__(self, data: EpisodeData, *, horizon: int, obs_horizon: int = 2, action_horizon: int = 8,
                 obs_keys: Sequence[str] = ("obs",), action_keys: Sequence[str] = ("action",),
                 key_map: Mapping[str, str] | None = None, episodes: Sequence[int] | np.ndarray | None = None,
                 pad_before: int | None = None, pad_after: int | None = None) -> None:
        if not 1 <= obs_horizon <= horizon:
            raise ValueError(f"obs_horizon must be in [1, horizon={horizon}], got {obs_horizon}")
        if not 1 <= action_horizon <= horizon - obs_horizon + 1:
            raise ValueError(f"action_horizon must be in [1, horizon - obs_horizon + 1 = {horizon - obs_horizon + 1}], "
                             f"got {action_horizon}")
        self.data = data
        self.horizon = int(horizon)
        self.obs_horizon = int(obs_horizon)
        self.action_horizon = int(action_horizon)
        self.pad_before = obs_horizon - 1 if pad_before is None else int(pad_before)
        self.pad_after = action_horizon - 1 if pad_after is None else int(pad_after)
        self.key_map = dict(key_map or {})
        self.obs_keys = list(obs_keys)
        self.action_keys = list(action_keys)
        overlap = set(self.obs_keys) & set(self.action_keys)
        if overlap:
            raise ValueError(f"keys {sorted(overlap)} are listed both as obs_keys and action_keys")
        for name in self.obs_keys + self.action_keys:
            key = self.key_map.get(name, name)
            if key not in data.arrays:
                raise KeyError(f"batch key {name!r} -> store key {key!r} is not loaded; available: {sorted(data.arrays)}")
        self.episodes = select_episodes(data, episodes)
        lengths = data.episode_lengths[self.episodes]
        local_ep, self.offsets = window_starts(lengths, self.horizon, self.pad_before, self.pad_after)
        ep = self.episodes[local_ep]
        self.starts = data.episode_starts[ep]
        self.ends = data.episode_ends[ep]

    def __len__(self) -> int:
        return int(self.offsets.shape[0])

    def __getitems__(self, indices: Sequence[int] | np.ndarray) -> dict[str, np.ndarray]:
        idx = np.asarray(indices, dtype=np.int64)
        rows, _ = window_rows(np.take(self.starts, idx), np.take(self.ends, idx), np.take(self.offsets, idx),
                              self.horizon)
        batch: dict[str, np.ndarray] = {}
        for name in self.obs_keys:
            batch[name] = gather_rows(self.data.arrays[self.key_map.get(name, name)], rows[:, :self.obs_horizon])
        for name in self.action_keys:
            batch[name] = gather_rows(self.data.arrays[self.key_map.get(name, name)], rows)
        return batch

    def __getitem__(self, index: int) -> dict[str, Any]:
        return unbatch(self.__getitems__([index]), 0)
