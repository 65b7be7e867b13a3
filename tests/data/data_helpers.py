"""Shared helpers for the data-layer tests: small synthetic episodes with known values."""

from __future__ import annotations

import numpy as np


def make_episode(length: int, obs_dim: int = 3, act_dim: int = 2, offset: float = 0.0,
                 terminal: bool = False) -> dict[str, np.ndarray]:
    """An episode whose obs row t is ``offset + t`` everywhere, so windows are easy to check by eye."""
    t = np.arange(length, dtype=np.float32)
    obs = np.repeat((offset + t)[:, None], obs_dim, axis=1)
    action = np.repeat((offset + t)[:, None] * -1.0, act_dim, axis=1).astype(np.float32)
    term = np.zeros(length, dtype=bool)
    trunc = np.zeros(length, dtype=bool)
    if terminal:
        term[-1] = True
    else:
        trunc[-1] = True
    return {"obs": obs, "action": action, "reward": (offset + t) / 10.0, "terminal": term, "truncated": trunc}
