"""Import a D4RL HDF5 dataset into an episode store.

D4RL files hold flat arrays over all steps: ``observations (N, d)``, ``actions (N, a)``,
``rewards (N,)``, ``terminals (N,)``, ``timeouts (N,)``, optionally ``next_observations`` and
``infos/*`` (e.g. ``infos/qpos``, ``infos/goal``), plus ``metadata/*`` attributes. An episode ends
at a step where ``terminals`` or ``timeouts`` is set. A time-out marks truncation, not
termination: that step gets ``truncated=True, terminal=False`` (a step flagged both is a true
terminal). Steps after the last end form a final episode that is marked truncated.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from dmzoo.data.card import statistics_card
from dmzoo.data.hdf5_utils import decode_attr, default_command, leaves, open_hdf5, read_dataset, require_file
from dmzoo.data.store import EpisodeStore, validate_episode

# D4RL name -> canonical name
KEY_MAP = {"observations": "obs", "actions": "action", "rewards": "reward", "next_observations": "next_obs"}
REQUIRED = ("observations", "actions", "rewards", "terminals")


def read_d4rl(path: str | os.PathLike) -> tuple[dict[str, np.ndarray], np.ndarray, dict[str, Any]]:
    """Read and validate a D4RL file: canonical arrays, episode lengths and file metadata."""
    path = require_file(path, "D4RL file")
    with open_hdf5(path) as f:
        where = str(path)
        raw = {k: read_dataset(f, k, where) for k in REQUIRED}
        if "timeouts" in f:
            raw["timeouts"] = read_dataset(f, "timeouts", where)
        if "next_observations" in f:
            raw["next_observations"] = read_dataset(f, "next_observations", where)
        infos = {}
        if "infos" in f and isinstance(f["infos"], h5py.Group):
            for name, node in leaves(f["infos"]).items():
                arr = node[()]
                if isinstance(arr, np.ndarray) and arr.dtype.kind in "biuf" and arr.ndim >= 1:
                    infos[f"info/{name}"] = np.asarray(arr)
        meta = {}
        if "metadata" in f and isinstance(f["metadata"], h5py.Group):
            for name, node in leaves(f["metadata"]).items():
                value = decode_attr(node[()])
                if isinstance(value, (str, int, float, bool)):
                    meta[name] = value
        meta.update({k: decode_attr(v) for k, v in f.attrs.items()})
    n = raw["observations"].shape[0]
    lengths_seen = {k: v.shape[0] if v.ndim else None for k, v in {**raw, **infos}.items()}
    ragged = {k: v for k, v in lengths_seen.items() if v != n}
    if ragged:
        raise ValueError(f"{path}: arrays must all have {n} rows like 'observations'; got {ragged}")
    if n == 0:
        raise ValueError(f"{path}: the file holds no steps")
    rewards = raw["rewards"]
    if rewards.ndim == 2 and rewards.shape[1] == 1:
        rewards = rewards[:, 0]
    terminals = _flags(raw["terminals"], "terminals", path)
    timeouts = _flags(raw["timeouts"], "timeouts", path) if "timeouts" in raw else np.zeros(n, dtype=bool)
    ends = np.nonzero(terminals | timeouts)[0] + 1
    if ends.size == 0 or ends[-1] != n:
        ends = np.append(ends, n)
    truncated = timeouts & ~terminals
    truncated[n - 1] |= not terminals[n - 1]  # an unfinished last episode is cut, not terminated
    data = {"obs": raw["observations"], "action": raw["actions"], "reward": rewards, "terminal": terminals,
            "truncated": truncated, **infos}
    if "next_observations" in raw:
        data["next_obs"] = raw["next_observations"]
    # validate_episode checks dtypes, ranks and NaN/inf of the whole file in one pass
    data, _ = validate_episode(data)
    return data, np.diff(ends, prepend=0), meta


def _flags(arr: np.ndarray, name: str, path: Path) -> np.ndarray:
    if arr.ndim == 2 and arr.shape[1] == 1:
        arr = arr[:, 0]
    if arr.ndim != 1:
        raise ValueError(f"{path}: {name!r} must have shape (N,), got {arr.shape}")
    if arr.dtype != np.bool_:
        if arr.dtype.kind not in "iuf" or not np.all((arr == 0) | (arr == 1)):
            raise ValueError(f"{path}: {name!r} must be bool or 0/1, got dtype {arr.dtype}")
        arr = arr.astype(bool)
    return arr


def import_d4rl(source: str | os.PathLike, out: str | os.PathLike, *, env_id: str | None = None,
                overwrite: bool = False, command: str | None = None) -> EpisodeStore:
    """Convert a D4RL HDF5 file into a store at ``out``; nothing is written if the file is invalid."""
    data, lengths, meta = read_d4rl(source)
    env = env_id or meta.get("env_id") or meta.get("env_name") or meta.get("gym_env") or ""
    attrs = {"source": f"d4rl:{Path(source).name}", "env_id": str(env), "command": command or default_command(),
             "source_format": "d4rl_hdf5", "source_metadata": meta}
    with EpisodeStore.create(out, attrs=attrs, overwrite=overwrite, keep_partial_on_error=False) as store:
        store.append_episodes(data, lengths)
        store.set_card(statistics_card(data, lengths, source_format="d4rl_hdf5"))
    return EpisodeStore.open(out)

