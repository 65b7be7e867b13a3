"""Import a Robomimic HDF5 file (low-dim and image observations, filter keys) into an episode store.

Robomimic layout::

    data/                       attrs: env_args (JSON: env_name, env_kwargs, ...), total
      demo_<N>/                 attrs: num_samples, model_file (MJCF for replaying states)
        actions (T, a)  rewards (T,)  dones (T,)  states (T, s)
        obs/<key>       (T, ...)   e.g. robot0_eef_pos (T, 3), agentview_image (T, 84, 84, 3) uint8
        next_obs/<key>  (T, ...)
    mask/<filter>               names of the demos in a split, e.g. mask/train, mask/valid, mask/20_percent

Every selected observation key is stored under its own name (``data/agentview_image``,
``data/robot0_eef_pos``), as diffusion_policy's converted Robomimic zarr files do, plus the
canonical ``obs`` / ``next_obs`` (the low-dim keys in ``low_dim_keys`` order, concatenated),
``action``, ``reward``, ``terminal`` (``dones``), ``truncated`` (last step of a demo that is not
done) and ``info/states`` (simulator states). Demos are taken in numeric order, optionally only
those of one filter key; their names are recorded in the store's attrs.
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from dmzoo.data.card import statistics_card
from dmzoo.data.hdf5_utils import decode_attr, default_command, flat_rows, open_hdf5, read_dataset, require_file
from dmzoo.data.store import EpisodeStore

_DEMO = re.compile(r"^demo_(\d+)$")


def is_image_dataset(ds: h5py.Dataset) -> bool:
    """Robomimic image observations are (T, H, W, C) uint8."""
    return ds.ndim == 4 and ds.dtype == np.uint8


def _demo_names(f: h5py.File, path: Path, filter_key: str | None) -> list[str]:
    if "data" not in f or not isinstance(f["data"], h5py.Group):
        raise ValueError(f"{path}: missing the 'data' group of a Robomimic file")
    demos = []
    for name in f["data"].keys():
        m = _DEMO.match(name)
        if m is None:
            raise ValueError(f"{path}: unexpected entry data/{name} (expected demo_<N> groups)")
        demos.append((int(m.group(1)), name))
    if not demos:
        raise ValueError(f"{path}: no demo_<N> groups under data/; the file is empty")
    names = [n for _, n in sorted(demos)]
    if filter_key is None:
        return names
    masks = f.get("mask")
    if masks is None or filter_key not in masks:
        available = sorted(masks.keys()) if isinstance(masks, h5py.Group) else []
        raise ValueError(f"{path}: filter key {filter_key!r} not found; available: {available}")
    selected = {decode_attr(v) for v in np.asarray(masks[filter_key][()]).reshape(-1)}
    unknown = sorted(selected - set(names))
    if unknown:
        raise ValueError(f"{path}: mask/{filter_key} lists demos that do not exist: {unknown[:5]}")
    return [n for n in names if n in selected]


def _obs_layout(f: h5py.File, demo: str, path: Path, obs_keys: Sequence[str] | None,
                low_dim_keys: Sequence[str] | None) -> tuple[list[str], list[str]]:
    group = f[f"data/{demo}"]
    if "obs" not in group:
        raise ValueError(f"{path}: data/{demo} has no 'obs' group")
    available = sorted(group["obs"].keys())
    keys = list(obs_keys) if obs_keys is not None else available
    missing = [k for k in keys if k not in available]
    if missing:
        raise ValueError(f"{path}: observation keys {missing} not in data/{demo}/obs (available {available})")
    low = [k for k in keys if not is_image_dataset(group["obs"][k])] if low_dim_keys is None else list(low_dim_keys)
    bad = [k for k in low if k not in keys or is_image_dataset(group["obs"][k])]
    if bad:
        raise ValueError(f"{path}: low_dim_keys {bad} must be selected non-image observation keys")
    return keys, low


def _read_demo(group: h5py.Group, where: str, keys: list[str], low: list[str]) -> dict[str, np.ndarray]:
    actions = read_dataset(group, "actions", where)
    t = actions.shape[0] if actions.ndim else 0
    if t == 0:
        raise ValueError(f"{where}: demo has no steps")
    ep: dict[str, np.ndarray] = {"action": actions.reshape(t, -1)}
    ep["reward"] = flat_rows(read_dataset(group, "rewards", where), t, f"{where}/rewards")[:, 0]
    dones = flat_rows(read_dataset(group, "dones", where), t, f"{where}/dones")[:, 0]
    ep["terminal"] = dones
    truncated = np.zeros(t, dtype=bool)
    truncated[-1] = not bool(dones[-1])
    ep["truncated"] = truncated
    if "states" in group:
        ep["info/states"] = flat_rows(read_dataset(group, "states", where), t, f"{where}/states")
    obs_group = group["obs"]
    for k in keys:
        if k not in obs_group:
            raise ValueError(f"{where}: missing observation obs/{k}")
        arr = read_dataset(obs_group, k, f"{where}/obs")
        if arr.shape[0] != t:
            raise ValueError(f"{where}/obs/{k}: has {arr.shape[0]} rows, expected {t}")
        ep[k] = arr
    if low:
        ep["obs"] = np.concatenate([ep[k].reshape(t, -1).astype(np.float32) for k in low], axis=1)
        if "next_obs" in group and all(k in group["next_obs"] for k in low):
            nxt = [flat_rows(read_dataset(group["next_obs"], k, f"{where}/next_obs"), t, f"{where}/next_obs/{k}")
                   for k in low]
            ep["next_obs"] = np.concatenate([a.astype(np.float32) for a in nxt], axis=1)
    return ep


def import_robomimic(source: str | os.PathLike, out: str | os.PathLike, *, obs_keys: Sequence[str] | None = None,
                     low_dim_keys: Sequence[str] | None = None, filter_key: str | None = None,
                     env_id: str | None = None, overwrite: bool = False, command: str | None = None) -> EpisodeStore:
    """Convert a Robomimic HDF5 file into a store at ``out``; on any invalid demo nothing is left behind.

    ``obs_keys`` selects observation keys (default: all); ``low_dim_keys`` which of them form the
    canonical ``obs`` (default: every non-image selected key, in file order); ``filter_key``
    restricts to the demos of ``mask/<filter_key>``.
    """
    path = require_file(source, "Robomimic file")
    with open_hdf5(path) as f:
        demos = _demo_names(f, path, filter_key)
        keys, low = _obs_layout(f, demos[0], path, obs_keys, low_dim_keys)
        env_args_raw = decode_attr(f["data"].attrs.get("env_args", "{}"))
        try:
            env_args = json.loads(env_args_raw) if isinstance(env_args_raw, str) else {}
        except json.JSONDecodeError as err:
            raise ValueError(f"{path}: data.attrs['env_args'] is not valid JSON: {err}") from err
        attrs: dict[str, Any] = {
            "source": f"robomimic:{path.name}" + (f"[{filter_key}]" if filter_key else ""),
            "env_id": env_id or str(env_args.get("env_name", "")), "command": command or default_command(),
            "source_format": "robomimic_hdf5", "env_args": env_args, "demos": demos, "obs_keys": keys,
            "low_dim_keys": low, "image_keys": [k for k in keys if k not in low and
                                               is_image_dataset(f[f"data/{demos[0]}/obs/{k}"])],
        }
        lengths, rewards, terminal, truncated = [], [], [], []
        with EpisodeStore.create(out, attrs=attrs, overwrite=overwrite, keep_partial_on_error=False) as store:
            for demo in demos:
                ep = _read_demo(f[f"data/{demo}"], f"{path}:data/{demo}", keys, low)
                store.append_episode(ep)
                lengths.append(ep["action"].shape[0])
                rewards.append(ep["reward"])
                terminal.append(np.asarray(ep["terminal"]).astype(bool))
                truncated.append(ep["truncated"])
            card = statistics_card({"reward": np.concatenate(rewards), "terminal": np.concatenate(terminal),
                                    "truncated": np.concatenate(truncated)}, lengths, source_format="robomimic_hdf5")
            # Robomimic's sparse reward is 1 on success steps: a demo succeeded if it ever got reward 1.
            card["success_rate"] = float(np.mean([r.max() >= 1.0 for r in rewards]))
            store.set_card(card)
    return EpisodeStore.open(out)
