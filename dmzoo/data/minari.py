"""Import a Minari dataset by reading its on-disk HDF5 layout directly (no dependency on minari).

Minari versions refuse each other's datasets (0.5.3 will not load a 0.5.4 one), while the file
layout has stayed the same, so it is read with h5py:

    <dataset>/data/metadata.json     dataset_id, env_spec (JSON with the env id), counts, ...
    <dataset>/data/main_data.hdf5    one group ``episode_<id>`` per episode holding
        observations   (T+1, ...) — or a group of them for Dict/Tuple spaces (``_index_<i>``)
        actions        (T, ...)
        rewards, terminations, truncations   (T,)
        infos/         optional datasets with T or T+1 rows (the first row then comes from reset)

Observations become ``obs = observations[:-1]`` and ``next_obs = observations[1:]`` (the final
observation of a truncated episode is kept this way). For Dict observations every leaf is stored
as ``info/obs/<path>`` and ``obs``/``next_obs`` are the leaves in ``obs_keys`` order
(default: sorted, numbers in natural order) flattened and concatenated, e.g. ``("observation", "desired_goal")`` for mazes.
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from dmzoo.data.card import statistics_card
from dmzoo.data.hdf5_utils import default_command, flat_rows, leaves, open_hdf5, read_dataset, require_file
from dmzoo.data.store import EpisodeStore

MAIN_FILE = "main_data.hdf5"
METADATA_FILE = "metadata.json"
_EPISODE = re.compile(r"^episode_(\d+)$")


def locate_minari(path: str | os.PathLike) -> tuple[Path, Path | None]:
    """``(main_data.hdf5, metadata.json or None)`` for a dataset folder, its data folder or the file."""
    path = require_file(path, "Minari dataset")
    if path.is_file():
        main = path
    elif (path / MAIN_FILE).is_file():
        main = path / MAIN_FILE
    elif (path / "data" / MAIN_FILE).is_file():
        main = path / "data" / MAIN_FILE
    else:
        raise FileNotFoundError(f"{path} holds no {MAIN_FILE} (expected <dataset>/data/{MAIN_FILE})")
    meta = main.parent / METADATA_FILE
    return main, meta if meta.is_file() else None


def _read_metadata(meta_path: Path | None) -> dict[str, Any]:
    if meta_path is None:
        return {}
    try:
        meta = json.loads(meta_path.read_text())
    except json.JSONDecodeError as err:
        raise ValueError(f"{meta_path} is not valid JSON: {err}") from err
    if not isinstance(meta, dict):
        raise ValueError(f"{meta_path} must hold a JSON object, got {type(meta).__name__}")
    return meta


def _env_id(meta: dict[str, Any]) -> str:
    spec = meta.get("env_spec")
    if isinstance(spec, str):
        try:
            spec = json.loads(spec)
        except json.JSONDecodeError:
            spec = None
    if isinstance(spec, dict) and spec.get("id"):
        return str(spec["id"])
    return str(meta.get("env_id") or meta.get("dataset_id") or "")


def _natural_key(name: str) -> list[Any]:
    """Sort ``_index_2`` before ``_index_10`` (Tuple-space leaves)."""
    return [int(part) if part.isdigit() else part for part in re.split(r"(\d+)", name)]


def _episode_names(f: h5py.File, where: str) -> list[str]:
    names = []
    for name in f.keys():
        m = _EPISODE.match(name)
        if m is None:
            raise ValueError(f"{where}: unexpected top-level entry {name!r} (expected episode_<id> groups)")
        names.append((int(m.group(1)), name))
    if not names:
        raise ValueError(f"{where}: no episode_<id> groups; the dataset is empty")
    return [n for _, n in sorted(names)]


def _read_episode(group: h5py.Group, where: str, obs_keys: Sequence[str] | None) -> dict[str, np.ndarray]:
    actions = read_dataset(group, "actions", where)
    t = actions.shape[0] if actions.ndim else 0
    if t == 0:
        raise ValueError(f"{where}: episode has no steps")
    episode: dict[str, np.ndarray] = {"action": actions.reshape(t, -1)}
    episode["reward"] = flat_rows(read_dataset(group, "rewards", where), t, f"{where}/rewards")[:, 0]
    episode["terminal"] = flat_rows(read_dataset(group, "terminations", where), t, f"{where}/terminations")[:, 0]
    episode["truncated"] = flat_rows(read_dataset(group, "truncations", where), t, f"{where}/truncations")[:, 0]
    if "observations" not in group:
        raise ValueError(f"{where}: missing required entry 'observations'")
    node = group["observations"]
    if isinstance(node, h5py.Dataset):
        obs = read_dataset(group, "observations", where)
        obs = flat_rows(obs, t + 1, f"{where}/observations (T+1 rows)")
    else:
        parts = {name: np.asarray(ds[()]) for name, ds in leaves(node).items()}
        if not parts:
            raise ValueError(f"{where}: 'observations' group is empty")
        order = list(obs_keys) if obs_keys else sorted(parts, key=_natural_key)
        missing = [k for k in order if k not in parts]
        if missing:
            raise ValueError(f"{where}: observation keys {missing} not found; available {sorted(parts)}")
        for name, arr in parts.items():
            if arr.dtype.kind not in "biuf":
                raise ValueError(f"{where}: observations/{name} has dtype {arr.dtype}; expected numbers")
            arr = flat_rows(arr, t + 1, f"{where}/observations/{name} (T+1 rows)")
            episode[f"info/obs/{name}"] = arr[:-1]
            parts[name] = arr
        obs = np.concatenate([parts[k].astype(np.float32) for k in order], axis=1)
    episode["obs"], episode["next_obs"] = obs[:-1], obs[1:]
    if "infos" in group and isinstance(group["infos"], h5py.Group):
        for name, ds in leaves(group["infos"]).items():
            arr = np.asarray(ds[()])
            if arr.dtype.kind not in "biuf" or arr.ndim == 0:
                continue  # strings and scalars carry no per-step data
            if arr.shape[0] == t + 1:
                arr = arr[1:]  # row 0 is the reset info; row k+1 came with step k
            episode[f"info/{name}"] = flat_rows(arr, t, f"{where}/infos/{name}") if arr.ndim > 2 else arr
    return episode


def iter_minari(path: str | os.PathLike, obs_keys: Sequence[str] | None = None) -> Iterator[dict[str, np.ndarray]]:
    """Episodes of a Minari dataset as canonical dicts, in episode-id order."""
    main, _ = locate_minari(path)
    with open_hdf5(main) as f:
        for name in _episode_names(f, str(main)):
            if not isinstance(f[name], h5py.Group):
                raise ValueError(f"{main}: {name} is not a group")
            yield _read_episode(f[name], f"{main}:{name}", obs_keys)


def import_minari(source: str | os.PathLike, out: str | os.PathLike, *, obs_keys: Sequence[str] | None = None,
                  env_id: str | None = None, overwrite: bool = False, command: str | None = None) -> EpisodeStore:
    """Convert a Minari dataset into a store at ``out``; on any invalid episode nothing is left behind."""
    main, meta_path = locate_minari(source)
    meta = _read_metadata(meta_path)
    attrs = {"source": f"minari:{meta.get('dataset_id') or Path(source).name}",
             "env_id": env_id or _env_id(meta), "command": command or default_command(),
             "source_format": "minari_hdf5",
             "source_metadata": {k: v for k, v in meta.items() if isinstance(v, (str, int, float, bool))}}
    lengths, rewards, terminal, truncated, success = [], [], [], [], []
    with EpisodeStore.create(out, attrs=attrs, overwrite=overwrite, keep_partial_on_error=False) as store:
        for episode in iter_minari(main, obs_keys):
            store.append_episode(episode)
            lengths.append(episode["action"].shape[0])
            rewards.append(episode["reward"])
            terminal.append(episode["terminal"])
            truncated.append(episode["truncated"])
            if "info/success" in episode:
                success.append(episode["info/success"])
        summary = {"reward": np.concatenate(rewards), "terminal": np.concatenate(terminal),
                   "truncated": np.concatenate(truncated)}
        if len(success) == len(lengths):
            summary["info/success"] = np.concatenate(success)
        store.set_card(statistics_card(summary, lengths, source_format="minari_hdf5"))
    return EpisodeStore.open(out)
