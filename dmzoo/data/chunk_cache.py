"""Row access to a large on-disk Zarr array through an LRU cache of decoded chunks.

Image keys (PushT ``img`` is 96x96x3 per step) are too large to load whole for every task, and
reading single rows from Zarr decodes a full chunk each time. This wrapper decodes each chunk
once and keeps the most recently used ones. It reopens the store lazily in every process, so a
``DataLoader`` with ``num_workers > 0`` pickles only the path (each worker gets its own cache).

Random windows hit every chunk equally, so the cache works best when it holds the whole array
(``cache_bytes`` >= the array's decoded size, per worker); a miss costs about 1 ms (one ~256 KiB
chunk decoded). Measured on 96x96x3 frames, batch 64, H=16 windows with 2 frames each: about
3-4k windows/s with a cache that holds the array, about 500/s when it holds a sixth of it.
"""

from __future__ import annotations

import os
from collections import OrderedDict
from pathlib import Path
from typing import Any

import numpy as np
import zarr


class ChunkCachedArray:
    """``data/<key>`` of the store at ``path`` with ``__getitem__`` for integer index arrays/slices."""

    def __init__(self, path: str | os.PathLike, key: str, cache_bytes: int = 256 << 20) -> None:
        self.path = Path(path)
        self.key = key
        self.cache_bytes = int(cache_bytes)
        self._array: zarr.Array | None = None
        self._zip: Any = None
        self._cache: OrderedDict[int, np.ndarray] = OrderedDict()
        self._cached_bytes = 0
        self.hits = 0
        self.misses = 0
        arr = self._open()
        self.shape: tuple[int, ...] = tuple(arr.shape)
        self.dtype = np.dtype(arr.dtype)
        self.chunk_rows = int(arr.chunks[0])

    def _open(self) -> zarr.Array:
        if self._array is None:
            if self.path.is_file() and self.path.suffix == ".zip":
                self._zip = zarr.storage.ZipStore(self.path, mode="r")
                group = zarr.open_group(self._zip, mode="r")
            else:
                group = zarr.open_group(self.path, mode="r")
            self._array = group[f"data/{self.key}"]
        return self._array

    def __getstate__(self) -> dict[str, Any]:
        # Workers reopen the store themselves; open handles and cached chunks do not travel.
        state = self.__dict__.copy()
        state.update(_array=None, _zip=None, _cache=OrderedDict(), _cached_bytes=0)
        return state

    def __len__(self) -> int:
        return self.shape[0]

    def _chunk(self, c: int) -> np.ndarray:
        chunk = self._cache.get(c)
        if chunk is not None:
            self._cache.move_to_end(c)
            self.hits += 1
            return chunk
        self.misses += 1
        start = c * self.chunk_rows
        chunk = np.asarray(self._open()[start:start + self.chunk_rows])
        self._cache[c] = chunk
        self._cached_bytes += chunk.nbytes
        while self._cached_bytes > self.cache_bytes and len(self._cache) > 1:
            _, old = self._cache.popitem(last=False)
            self._cached_bytes -= old.nbytes
        return chunk

    def __getitem__(self, index: Any) -> np.ndarray:
        if isinstance(index, slice):
            index = np.arange(*index.indices(self.shape[0]))
        idx = np.asarray(index, dtype=np.int64)
        scalar = idx.ndim == 0
        flat = idx.reshape(-1)
        if flat.size and (flat.min() < -self.shape[0] or flat.max() >= self.shape[0]):
            raise IndexError(f"row index out of range for {self.key!r} with {self.shape[0]} rows")
        flat = flat % max(1, self.shape[0])
        out = np.empty((flat.shape[0],) + self.shape[1:], dtype=self.dtype)
        chunks = flat // self.chunk_rows
        for c in np.unique(chunks):
            sel = np.nonzero(chunks == c)[0]
            out[sel] = self._chunk(int(c))[flat[sel] - c * self.chunk_rows]
        out = out.reshape(idx.shape + self.shape[1:])
        return out[()] if scalar else out
