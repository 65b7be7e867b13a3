"""One entry point for every importer: detect a source's format and convert it to an episode store."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import h5py

from dmzoo.data.store import EpisodeStore

FORMATS = ("d4rl", "minari", "robomimic", "diffusion_policy")


def detect_format(source: str | os.PathLike) -> str:
    """Guess the format of ``source`` from its layout; ``ValueError`` if it matches none."""
    path = Path(source).expanduser()
    if not path.exists():
        raise FileNotFoundError(f"source {path} does not exist")
    if path.is_dir():
        if (path / "main_data.hdf5").is_file() or (path / "data" / "main_data.hdf5").is_file():
            return "minari"
        if any((path / name).exists() for name in (".zgroup", "zarr.json")):
            return "diffusion_policy"
        raise ValueError(f"{path}: folder is neither a Minari dataset (data/main_data.hdf5) nor a zarr store")
    if path.suffix == ".zip":
        return "diffusion_policy"
    try:
        with h5py.File(path, "r") as f:
            if "observations" in f and "actions" in f:
                return "d4rl"
            if "data" in f and isinstance(f["data"], h5py.Group) and any(k.startswith("demo_") for k in f["data"]):
                return "robomimic"
            if any(k.startswith("episode_") for k in f.keys()):
                return "minari"
    except OSError as err:
        raise ValueError(f"{path}: not an HDF5 file, a zarr store or a Minari dataset ({err})") from err
    raise ValueError(f"{path}: HDF5 layout matches no known format (expected D4RL 'observations', Robomimic "
                     "'data/demo_N' or Minari 'episode_N')")


def convert(source: str | os.PathLike, out: str | os.PathLike, *, format: str | None = None,
            overwrite: bool = False, command: str | None = None, **options: Any) -> EpisodeStore:
    """Convert ``source`` into a store at ``out``; ``options`` go to the format's importer.

    Importers take: d4rl ``env_id``; minari ``obs_keys, env_id``; robomimic ``obs_keys,
    low_dim_keys, filter_key, env_id``; diffusion_policy ``keys, rename, env_id``. An option the
    importer does not take raises ``TypeError``.
    """
    fmt = format or detect_format(source)
    if fmt == "d4rl":
        from dmzoo.data.d4rl import import_d4rl as importer
    elif fmt == "minari":
        from dmzoo.data.minari import import_minari as importer
    elif fmt == "robomimic":
        from dmzoo.data.robomimic import import_robomimic as importer
    elif fmt == "diffusion_policy":
        from dmzoo.data.replay_zarr import import_replay_zarr as importer
    else:
        raise ValueError(f"format must be one of {FORMATS}, got {fmt!r}")
    return importer(source, out, overwrite=overwrite, command=command, **options)
