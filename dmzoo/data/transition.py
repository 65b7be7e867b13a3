"""Transitions ``(s, a, r, s', terminal)`` for DQL, IDQL, EDP, QGPO, SfBC and SynthER.

``s'`` is ``next_obs`` when the store has it, otherwise the next row of ``obs`` in the same
episode. The last step of an episode has no next row: it is kept when it is a true terminal
(``s'`` is then irrelevant and set to ``s``) and dropped when the episode was truncated, as in
D4RL's ``qlearning_dataset``.

Reward normalisation (``reward_normalization``):

* ``None``: raw rewards, then ``reward_scale * r + reward_shift``;
* ``"returns_range"``: ``r * max_episode_steps / (max_return - min_return)`` over the dataset's
  episodes (IQL/IDQL/CleanDiffuser's locomotion setting, ``max_episode_steps=1000``);
* ``"standard"``: ``(r - mean) / std``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

from dmzoo.data.windows import EpisodeData, select_episodes, take_rows, unbatch

REWARD_NORMALIZATIONS = (None, "returns_range", "standard")


class TransitionDataset(torch.utils.data.Dataset):
    """Batches of ``obs, action, reward (B, 1), next_obs, terminal (B, 1) float``.

    ``reward_stats`` (``mean, std, min_return, max_return``) overrides the statistics computed on
    ``episodes``; ``self.reward_stats`` holds the ones used.
    """

    def __init__(self, data: EpisodeData, *, obs_key: str = "obs", action_key: str = "action",
                 reward_key: str = "reward", terminal_key: str = "terminal", next_obs_key: str = "next_obs",
                 reward_normalization: str | None = None, max_episode_steps: int = 1000, reward_scale: float = 1.0,
                 reward_shift: float = 0.0, episodes: Sequence[int] | np.ndarray | None = None,
                 reward_stats: dict[str, float] | None = None) -> None:
        if reward_normalization not in REWARD_NORMALIZATIONS:
            raise ValueError(f"reward_normalization must be one of {REWARD_NORMALIZATIONS}, got {reward_normalization!r}")
        for key in (obs_key, action_key, reward_key):
            if key not in data.arrays:
                raise KeyError(f"store key {key!r} is not loaded; available: {sorted(data.arrays)}")
        self.data = data
        self.obs = data.arrays[obs_key]
        self.action = data.arrays[action_key]
        n = self.obs.shape[0]
        terminal = (np.asarray(data.arrays[terminal_key]).reshape(-1).astype(bool) if terminal_key in data.arrays
                    else np.zeros(n, dtype=bool))
        self.has_next_obs = next_obs_key in data.arrays
        episodes_sel = select_episodes(data, episodes)
        in_selected = np.zeros(data.num_episodes, dtype=bool)
        in_selected[episodes_sel] = True
        keep = in_selected[data.step_episode()]
        last = np.zeros(n, dtype=bool)
        last[data.episode_ends - 1] = True
        if not self.has_next_obs:
            keep &= ~last | terminal  # a truncated last step has no s'
        self.index = np.nonzero(keep)[0]
        if self.has_next_obs:
            self.next_index = None
            self.next_obs = data.arrays[next_obs_key]
        else:
            # next row, except on a terminal last step where s' := s (masked by terminal anyway)
            self.next_index = np.where(last, np.arange(n), np.arange(n) + 1)
            self.next_obs = self.obs
        self.terminal = terminal.astype(np.float32)
        rewards = np.asarray(data.arrays[reward_key], dtype=np.float64).reshape(-1)
        # A validation split passes the training split's statistics so both use the same scale.
        self.reward_stats = dict(reward_stats) if reward_stats else _reward_statistics(rewards, data, episodes_sel)
        if reward_normalization == "returns_range":
            span = self.reward_stats["max_return"] - self.reward_stats["min_return"]
            if span <= 0:
                raise ValueError("returns_range normalisation needs episodes with different returns "
                                 f"(all returns equal {self.reward_stats['max_return']})")
            rewards = rewards * (max_episode_steps / span)
        elif reward_normalization == "standard":
            rewards = (rewards - self.reward_stats["mean"]) / max(self.reward_stats["std"], 1e-8)
        self.reward = (reward_scale * rewards + reward_shift).astype(np.float32)

    def __len__(self) -> int:
        return int(self.index.shape[0])

    def __getitems__(self, indices: Sequence[int] | np.ndarray) -> dict[str, np.ndarray]:
        rows = np.take(self.index, np.asarray(indices, dtype=np.int64))
        nxt = rows if self.next_index is None else np.take(self.next_index, rows)
        return {
            "obs": take_rows(self.obs, rows),
            "action": take_rows(self.action, rows),
            "reward": np.take(self.reward, rows)[:, None],
            "next_obs": take_rows(self.next_obs, nxt),
            "terminal": np.take(self.terminal, rows)[:, None],
        }

    def __getitem__(self, index: int) -> dict[str, Any]:
        return unbatch(self.__getitems__([index]), 0)


def _reward_statistics(rewards: np.ndarray, data: EpisodeData, episodes: np.ndarray) -> dict[str, float]:
    returns = np.add.reduceat(rewards, data.episode_starts)[episodes] if rewards.size else np.zeros(1)
    step_mask = np.isin(data.step_episode(), episodes)
    sel = rewards[step_mask] if step_mask.any() else np.zeros(1)
    return {"mean": float(sel.mean()), "std": float(sel.std()), "min_return": float(returns.min()),
            "max_return": float(returns.max())}
