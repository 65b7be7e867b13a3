"""Small helpers the HDF5 converters share: reading datasets with clear errors, provenance attrs."""

from __future__ import annotations

import os
import shlex
import sys
from pathlib import Path
from typing import Any

import h5py
import numpy as np


def require_file(path: str | os.PathLike, what: str) -> Path:
    """``path`` as a Path, or ``FileNotFoundError`` naming what was expected there."""
    path = Path(path).expanduser()
    if not path.exists():
        raise FileNotFoundError(f"{what} {path} does not exist")
    return path


def open_hdf5(path: Path) -> h5py.File:
    """Open an HDF5 file read-only; a non-HDF5 file gives a ``ValueError`` naming it."""
    try:
        return h5py.File(path, "r")
    except OSError as err:
        raise ValueError(f"{path} is not a readable HDF5 file: {err}") from err


def read_dataset(group: h5py.Group, key: str, where: str) -> np.ndarray:
    """``group[key][()]`` as numpy; ``ValueError`` if missing or not a dataset."""
    if key not in group:
        raise ValueError(f"{where}: missing required dataset {key!r} (found {sorted(group.keys())})")
    node = group[key]
    if not isinstance(node, h5py.Dataset):
        raise ValueError(f"{where}: {key!r} is a group, expected a dataset")
    arr = node[()]
    if isinstance(arr, bytes) or (isinstance(arr, np.ndarray) and arr.dtype.kind in "OSU"):
        raise ValueError(f"{where}: dataset {key!r} holds strings/objects (dtype {getattr(arr, 'dtype', 'bytes')}), "
                         "expected numbers")
    return np.asarray(arr)


def leaves(group: h5py.Group, prefix: str = "") -> dict[str, h5py.Dataset]:
    """All datasets below ``group`` keyed by their relative path (nested groups joined by '/')."""
    out: dict[str, h5py.Dataset] = {}
    for name, node in group.items():
        path = f"{prefix}{name}"
        if isinstance(node, h5py.Group):
            out.update(leaves(node, prefix=f"{path}/"))
        else:
            out[path] = node
    return out


def flat_rows(arr: np.ndarray, length: int, where: str) -> np.ndarray:
    """``arr`` with ``length`` rows flattened to ``(length, -1)``; scalars per step become one column."""
    if arr.shape[0] != length:
        raise ValueError(f"{where}: has {arr.shape[0]} rows, expected {length}")
    return arr.reshape(length, -1)


def default_command() -> str:
    """The command line that produced a store (recorded in its metadata)."""
    return " ".join(shlex.quote(a) for a in [Path(sys.argv[0]).name, *sys.argv[1:]])


def decode_attr(value: Any) -> Any:
    """HDF5 attribute to a JSON-friendly value (bytes -> str, numpy -> python)."""
    if isinstance(value, bytes):
        return value.decode("utf-8", errors="replace")
    if isinstance(value, np.ndarray):
        return [decode_attr(v) for v in value.tolist()]
    if isinstance(value, np.generic):
        return value.item()
    return value
