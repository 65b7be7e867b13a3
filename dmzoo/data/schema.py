"""Canonical key names of episode stores and the checks every appended episode passes.

``obs`` (T, obs_dim) float, ``action`` (T, act_dim) float, ``reward`` (T,) float, ``terminal``
(T,) bool (s_{t+1} is a true terminal state), ``truncated`` (T,) bool (the episode was cut by a
time limit after step t); optional ``next_obs`` (T, obs_dim) and free-form ``info/<name>`` keys.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

CANONICAL_KEYS = ("obs", "action", "reward", "terminal", "truncated")
# Keys whose layout every writer must respect (the samplers rely on it).
_BOOL_KEYS = ("terminal", "truncated")
_VECTOR_KEYS = ("obs", "action", "next_obs")
_SCALAR_KEYS = ("reward",)


def validate_episode(episode: Mapping[str, Any]) -> tuple[dict[str, np.ndarray], int]:
    """Check one episode dict and return it as numpy arrays with its length.

    Raises ``ValueError`` for empty episodes, arrays of different lengths, object/string dtypes,
    NaN/inf in float arrays and canonical keys with the wrong rank or dtype.
    """
    if not isinstance(episode, Mapping) or not episode:
        raise ValueError(f"an episode must be a non-empty mapping of key -> array, got {type(episode).__name__}")
    arrays: dict[str, np.ndarray] = {}
    lengths: dict[str, int] = {}
    for key, value in episode.items():
        if not isinstance(key, str) or not key or key.startswith("/") or key.endswith("/") or "//" in key:
            raise ValueError(f"episode key {key!r} is not a valid name (expected e.g. 'obs' or 'info/success')")
        arr = np.asarray(value)
        if arr.dtype.kind not in "biuf":
            raise ValueError(f"episode key {key!r} has dtype {arr.dtype}; expected bool, integer or float")
        if arr.ndim == 0:
            raise ValueError(f"episode key {key!r} is a scalar; expected an array with a leading time axis")
        if arr.dtype.kind == "f" and not np.all(np.isfinite(arr)):
            raise ValueError(f"episode key {key!r} contains NaN or inf values")
        if key in _BOOL_KEYS:
            if arr.dtype != np.bool_:
                if arr.dtype.kind in "iuf" and np.all((arr == 0) | (arr == 1)):
                    arr = arr.astype(np.bool_)
                else:
                    raise ValueError(f"episode key {key!r} must be bool (or 0/1), got dtype {arr.dtype}")
            if arr.ndim != 1:
                raise ValueError(f"episode key {key!r} must have shape (T,), got {arr.shape}")
        if key in _SCALAR_KEYS and arr.ndim != 1:
            raise ValueError(f"episode key {key!r} must have shape (T,), got {arr.shape}")
        if key in _VECTOR_KEYS and arr.ndim != 2:
            raise ValueError(f"episode key {key!r} must have shape (T, dim), got {arr.shape}")
        arrays[key] = arr
        lengths[key] = arr.shape[0]
    distinct = set(lengths.values())
    if len(distinct) != 1:
        raise ValueError(f"episode arrays have different lengths: {lengths}")
    length = distinct.pop()
    if length == 0:
        raise ValueError("episode is empty (length 0); every episode needs at least one step")
    return arrays, length
