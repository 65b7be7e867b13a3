"""The canonical episode store: a Zarr group holding episodes concatenated over time.

Layout (the same as diffusion_policy's ``ReplayBuffer``, so its PushT / Kitchen / Robomimic zarr
files open directly)::

    <store>/
      data/<key>            arrays of shape (num_steps, ...), episodes concatenated over time
      data/info/<name>      optional per-step extras (success flags, goals, ...)
      meta/episode_ends     int64 (num_episodes,), exclusive end index of every episode
      card.json, README.md  the data card (stores written by dmzoo only)

Canonical low-dimensional key names, used by every converter and generator:

``obs``       (T, obs_dim) float   observation s_t at step t
``action``    (T, act_dim) float   action a_t taken at s_t
``reward``    (T,) float           reward r_t received for (s_t, a_t)
``terminal``  (T,) bool            True where s_{t+1} is a true terminal state (MDP ends)
``truncated`` (T,) bool            True on the last step of an episode cut by a time limit

``next_obs`` (T, obs_dim) may be stored when the source has it (the last step of an episode has no
following row of ``obs``). diffusion_policy files keep their own keys (``state``, ``action``,
``keypoint``, ``img``); the DataModules take a key map.

Writes are atomic: :meth:`EpisodeStore.create` writes into a hidden sibling ``.<name>.partial``
and renames it onto the final path when the ``with`` block exits cleanly. An interrupted run
leaves the partial store behind, and ``resume=True`` continues it.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import os
import shutil
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import zarr

from dmzoo.data.card import jsonable, render_card_markdown
from dmzoo.data.schema import CANONICAL_KEYS, validate_episode

__all__ = ["CANONICAL_KEYS", "EpisodeStore", "partial_path", "validate_episode"]

FORMAT_VERSION = 1
_RESERVED_ATTRS = ("dmzoo_format", "num_episodes", "num_steps", "keys", "checksum", "card", "created")
# ~1 MiB of raw data per chunk: big enough for fast sequential reads, small enough for random
# window access of images through the chunk cache.
DEFAULT_CHUNK_BYTES = 1 << 20
CARD_JSON = "card.json"
CARD_MARKDOWN = "README.md"


def partial_path(path: str | os.PathLike) -> Path:
    """The temporary sibling a store is written to before it is renamed onto ``path``."""
    path = Path(path)
    return path.with_name(f".{path.name}.partial")


def _array_hasher(key: str, dtype: np.dtype, step_shape: tuple[int, ...]) -> Any:
    h = hashlib.sha256()
    h.update(f"{key}|{dtype.str}|{tuple(int(d) for d in step_shape)}".encode())
    return h


def _digest(hashers: Mapping[str, Any]) -> dict[str, Any]:
    per_key = {k: hashers[k].hexdigest() for k in sorted(hashers)}
    total = hashlib.sha256()
    for k in sorted(per_key):
        total.update(per_key[k].encode())
    return {"algorithm": "sha256", "total": total.hexdigest(), "arrays": per_key}


def _chunk_length(step_shape: tuple[int, ...], dtype: np.dtype, chunk_bytes: int) -> int:
    step_bytes = max(1, int(np.prod(step_shape, dtype=np.int64)) * dtype.itemsize)
    if len(step_shape) >= 2 and dtype == np.uint8:
        # Images are read as random windows through the chunk cache; a miss decodes a whole
        # chunk, so a quarter of the usual size (~9 PushT frames) keeps misses cheap.
        chunk_bytes = max(1, chunk_bytes // 4)
    return max(1, chunk_bytes // step_bytes)


def _compressor(dtype: np.dtype) -> zarr.codecs.BloscCodec:
    # Bit-shuffle helps floats and bools; byte-shuffle is better for uint8 images.
    shuffle = "shuffle" if dtype.itemsize == 1 and dtype.kind == "u" else "bitshuffle"
    return zarr.codecs.BloscCodec(cname="zstd", clevel=3, shuffle=shuffle)


class EpisodeStore:
    """A Zarr episode store, opened for reading (:meth:`open`) or writing (:meth:`create`)."""

    def __init__(self, group: zarr.Group, path: Path, *, writable: bool, final_path: Path | None = None,
                 overwrite: bool = False, chunk_bytes: int = DEFAULT_CHUNK_BYTES,
                 keep_partial_on_error: bool = True, zip_store: Any = None) -> None:
        # Use :meth:`open` or :meth:`create`; the constructor only wires the pieces together.
        self._group = group
        self.path = path
        self._writable = writable
        self._final_path = final_path
        self._overwrite = overwrite
        self._chunk_bytes = int(chunk_bytes)
        self._keep_partial_on_error = keep_partial_on_error
        self._zip_store = zip_store
        self._card: dict[str, Any] | None = None
        self._closed = False
        self._ends_cache: np.ndarray | None = None
        # Running per-key hashes of appended rows (None: unknown, recomputed from the store at close).
        self._hashers: dict[str, Any] | None = {} if writable else None

    # ------------------------------------------------------------------ construction
    @classmethod
    def create(cls, path: str | os.PathLike, attrs: Mapping[str, Any] | None = None, *, resume: bool = False,
               overwrite: bool = False, chunk_bytes: int = DEFAULT_CHUNK_BYTES,
               keep_partial_on_error: bool = True) -> EpisodeStore:
        """Start writing a store at ``path`` (use as a context manager).

        The store is written to :func:`partial_path` and renamed onto ``path`` when the ``with``
        block exits without an exception. ``resume=True`` reopens a partial store left by an
        interrupted run (``num_episodes`` says how many episodes it holds; a half-written last
        episode is dropped); otherwise a stale partial store is discarded. ``overwrite=False``
        raises ``FileExistsError`` if ``path`` already exists. ``keep_partial_on_error=False``
        deletes the partial store when the block raises (converters use it: no partial output).
        """
        path = Path(path)
        if path.exists() and not overwrite:
            raise FileExistsError(f"episode store {path} already exists (pass overwrite=True to replace it)")
        if not path.parent.is_dir():
            raise FileNotFoundError(f"parent folder of {path} does not exist")
        tmp = partial_path(path)
        user_attrs = jsonable(dict(attrs or {}))
        bad = sorted(set(user_attrs) & set(_RESERVED_ATTRS))
        if bad:
            raise ValueError(f"attrs {bad} are reserved by the store; choose other names")
        if resume and tmp.exists():
            group = zarr.open_group(tmp, mode="r+")
            if group.attrs.get("dmzoo_format") is None:
                raise ValueError(f"{tmp} is not a partial dmzoo episode store; remove it or pass resume=False")
            store = cls(group, tmp, writable=True, final_path=path, overwrite=overwrite, chunk_bytes=chunk_bytes,
                        keep_partial_on_error=keep_partial_on_error)
            store._repair_partial()
            store._hashers = None  # rows written by the interrupted run were not hashed here
            if user_attrs:
                group.attrs.update(user_attrs)
            store._card = group.attrs.get("card")
            return store
        if tmp.exists():
            shutil.rmtree(tmp)
        group = zarr.open_group(tmp, mode="w", zarr_format=3)
        group.create_group("data")
        meta = group.create_group("meta")
        meta.create_array("episode_ends", shape=(0,), chunks=(1 << 16,), dtype="int64")
        group.attrs.update({"dmzoo_format": FORMAT_VERSION, "keys": {},
                            "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
                            **user_attrs})
        return cls(group, tmp, writable=True, final_path=path, overwrite=overwrite, chunk_bytes=chunk_bytes,
                   keep_partial_on_error=keep_partial_on_error)

    @classmethod
    def open(cls, path: str | os.PathLike, *, verify: bool = False) -> EpisodeStore:
        """Open a finished store read-only and validate its structure.

        Accepts dmzoo stores, diffusion_policy ``ReplayBuffer`` zarr folders (zarr v2) and
        ``.zip`` zarr files. ``verify=True`` also recomputes the checksum of every array.
        Raises ``FileNotFoundError`` for a missing path and ``ValueError`` for a truncated or
        inconsistent store.
        """
        path = Path(path)
        if not path.exists():
            if partial_path(path).exists():
                raise FileNotFoundError(f"episode store {path} does not exist; an unfinished partial store "
                                        f"{partial_path(path)} does (resume its writer with resume=True)")
            raise FileNotFoundError(f"episode store {path} does not exist")
        zip_store = None
        try:
            if path.is_file() and path.suffix == ".zip":
                zip_store = zarr.storage.ZipStore(path, mode="r")
                group = zarr.open_group(zip_store, mode="r")
            else:
                group = zarr.open_group(path, mode="r")
        except (FileNotFoundError, KeyError, ValueError, TypeError) as err:
            raise ValueError(f"{path} is not a readable zarr group: {err}") from err
        store = cls(group, path, writable=False, zip_store=zip_store)
        store.validate(verify=verify)
        return store

    # ------------------------------------------------------------------ reading
    @property
    def attrs(self) -> dict[str, Any]:
        """Store metadata: source, env_id, command, created, checksum, ... (a copy)."""
        return dict(self._group.attrs)

    @property
    def card(self) -> dict[str, Any]:
        """The data card (statistics and provenance); empty if the store has none."""
        if self._card is not None:
            return dict(self._card)
        return dict(self._group.attrs.get("card") or {})

    @property
    def episode_ends(self) -> np.ndarray:
        """int64 (num_episodes,) exclusive end index of every episode."""
        if self._ends_cache is None:
            self._ends_cache = np.asarray(self._group["meta/episode_ends"][:], dtype=np.int64)
        return self._ends_cache.copy()

    @property
    def episode_lengths(self) -> np.ndarray:
        """int64 (num_episodes,) number of steps of every episode."""
        return np.diff(self.episode_ends, prepend=0)

    @property
    def num_episodes(self) -> int:
        return int(self.episode_ends.shape[0])

    @property
    def num_steps(self) -> int:
        ends = self.episode_ends
        return int(ends[-1]) if ends.size else 0

    def _data_arrays(self) -> dict[str, zarr.Array]:
        data = self._group.get("data")
        if data is None or not isinstance(data, zarr.Group):
            raise ValueError(f"{self.path} has no 'data' group (expected data/<key> arrays)")
        return {name: node for name, node in data.members(max_depth=None) if isinstance(node, zarr.Array)}

    @property
    def keys(self) -> list[str]:
        """Sorted data keys, nested ones as ``info/<name>``."""
        return sorted(self._data_arrays())

    def array(self, key: str) -> zarr.Array:
        """The Zarr array behind ``data/<key>`` (for chunked/lazy access to large keys)."""
        arrays = self._data_arrays()
        if key not in arrays:
            raise KeyError(f"key {key!r} not in store {self.path}; available: {sorted(arrays)}")
        return arrays[key]

    def shapes(self) -> dict[str, tuple[tuple[int, ...], str]]:
        """``key -> (per-step shape, dtype name)``."""
        return {k: (tuple(a.shape[1:]), str(a.dtype)) for k, a in sorted(self._data_arrays().items())}

    def episode(self, index: int, keys: list[str] | None = None) -> dict[str, np.ndarray]:
        """The arrays of episode ``index`` (negative indices count from the end)."""
        ends = self.episode_ends
        n = ends.shape[0]
        if not -n <= index < n:
            raise IndexError(f"episode index {index} out of range for a store with {n} episodes")
        index %= n
        start = int(ends[index - 1]) if index > 0 else 0
        arrays = self._data_arrays()
        wanted = sorted(arrays) if keys is None else keys
        return {k: np.asarray(self.array(k)[start:int(ends[index])]) for k in wanted}

    def load_memory(self, keys: list[str] | None = None) -> dict[str, np.ndarray]:
        """Read whole arrays into memory (low-dim training data: numpy slicing is ~1000x faster)."""
        arrays = self._data_arrays()
        wanted = sorted(arrays) if keys is None else keys
        missing = [k for k in wanted if k not in arrays]
        if missing:
            raise KeyError(f"keys {missing} not in store {self.path}; available: {sorted(arrays)}")
        return {k: np.asarray(arrays[k][:]) for k in wanted}

    def checksum(self) -> dict[str, Any]:
        """SHA-256 of every array's decoded contents (independent of chunking and compression).

        Each array hashes ``key|dtype|per-step shape`` followed by its rows in order, so a writer
        can hash rows as it appends them and get the same digest as reading the store back.
        """
        hashers: dict[str, Any] = {}
        arrays = dict(self._data_arrays())
        arrays["meta/episode_ends"] = self._group["meta/episode_ends"]
        for key in sorted(arrays):
            arr = arrays[key]
            h = _array_hasher(key, np.dtype(arr.dtype), tuple(arr.shape[1:]))
            rows = int(arr.shape[0]) if arr.ndim else 0
            row_bytes = max(1, int(np.prod(arr.shape[1:], dtype=np.int64)) * arr.dtype.itemsize)
            # Read whole chunks, ~16 MiB at a time, so hashing a large image array stays cheap in memory.
            step = max(arr.chunks[0], (16 * (1 << 20) // row_bytes) // arr.chunks[0] * arr.chunks[0]) if rows else 1
            for start in range(0, rows, step):
                h.update(np.ascontiguousarray(arr[start:start + step]).tobytes())
            hashers[key] = h
        return _digest(hashers)

    def validate(self, verify: bool = False) -> None:
        """Raise ``ValueError`` unless the store is structurally consistent (see :meth:`open`)."""
        group = self._group
        if "meta" not in group or "episode_ends" not in group["meta"]:
            raise ValueError(f"{self.path} has no meta/episode_ends array; not an episode store")
        raw = group["meta/episode_ends"]
        if raw.ndim != 1 or np.dtype(raw.dtype).kind not in "iu":
            raise ValueError(f"{self.path}: meta/episode_ends must be a 1-D integer array, got shape {raw.shape} "
                             f"dtype {raw.dtype}")
        self._ends_cache = None
        ends = self.episode_ends
        if ends.size and (ends[0] <= 0 or np.any(np.diff(ends) <= 0)):
            bad = int(np.argmax(np.diff(ends, prepend=0) <= 0))
            raise ValueError(f"{self.path}: meta/episode_ends must be strictly increasing and positive; "
                             f"entry {bad} is {int(ends[bad])} after {int(ends[bad - 1]) if bad else 0}")
        arrays = self._data_arrays()
        if not arrays:
            raise ValueError(f"{self.path}: the data group holds no arrays")
        n = self.num_steps
        lengths = {k: int(a.shape[0]) if a.ndim else -1 for k, a in arrays.items()}
        wrong = {k: v for k, v in lengths.items() if v != n}
        if wrong:
            raise ValueError(f"{self.path}: data arrays must all have episode_ends[-1] = {n} rows; got {wrong}")
        attrs = group.attrs
        if attrs.get("dmzoo_format") is not None:
            if attrs.get("num_steps") is not None and int(attrs["num_steps"]) != n:
                raise ValueError(f"{self.path}: metadata says {attrs['num_steps']} steps, arrays hold {n}")
            recorded = set((attrs.get("keys") or {}).keys())
            if recorded and recorded != set(arrays):
                raise ValueError(f"{self.path}: metadata lists keys {sorted(recorded)}, store holds {sorted(arrays)}")
            # dmzoo writes every chunk (write_empty_chunks), so a missing one means a truncated copy.
            for k, a in list(arrays.items()) + [("meta/episode_ends", raw)]:
                if a.nchunks_initialized != a.nchunks:
                    raise ValueError(f"{self.path}: array {k} has {a.nchunks_initialized} of {a.nchunks} chunks; "
                                     "the store is truncated")
        if verify:
            recorded_sum = attrs.get("checksum")
            if not recorded_sum:
                raise ValueError(f"{self.path}: verify=True but the store records no checksum")
            actual = self.checksum()
            if actual["total"] != recorded_sum.get("total"):
                bad_keys = [k for k, v in actual["arrays"].items() if recorded_sum.get("arrays", {}).get(k) != v]
                raise ValueError(f"{self.path}: checksum mismatch in {bad_keys}; the store is corrupted")

    # ------------------------------------------------------------------ writing
    def _require_writable(self) -> None:
        if not self._writable or self._closed:
            raise ValueError(f"store {self.path} is not open for writing")

    def _repair_partial(self) -> None:
        """Drop a half-written last episode left by an interrupted writer."""
        ends_arr = self._group["meta/episode_ends"]
        ends = np.asarray(ends_arr[:], dtype=np.int64)
        arrays = self._data_arrays()
        min_len = min((int(a.shape[0]) for a in arrays.values()), default=0)
        keep = 0
        prev = 0
        for e in ends:  # the valid prefix: increasing and backed by data in every array
            if e <= prev or e > min_len:
                break
            prev = int(e)
            keep += 1
        if keep != ends.shape[0]:
            ends_arr.resize((keep,))
        for a in arrays.values():
            if a.shape[0] != prev:
                a.resize((prev,) + tuple(a.shape[1:]))
        self._ends_cache = None

    def _ensure_arrays(self, arrays: Mapping[str, np.ndarray]) -> dict[str, zarr.Array]:
        existing = self._data_arrays()
        keys_meta = dict(self._group.attrs.get("keys") or {})
        if existing:
            if set(arrays) != set(existing):
                missing = sorted(set(existing) - set(arrays))
                extra = sorted(set(arrays) - set(existing))
                raise ValueError(f"episode keys differ from the store's: missing {missing}, unexpected {extra}")
            for k, arr in arrays.items():
                a = existing[k]
                if tuple(arr.shape[1:]) != tuple(a.shape[1:]):
                    raise ValueError(f"episode key {k!r} has per-step shape {arr.shape[1:]}, the store has "
                                     f"{tuple(a.shape[1:])}")
                if not np.can_cast(arr.dtype, a.dtype, casting="same_kind"):
                    raise ValueError(f"episode key {k!r} has dtype {arr.dtype}, the store has {a.dtype}")
            return existing
        data = self._group["data"]
        for k, arr in arrays.items():
            chunk = _chunk_length(arr.shape[1:], arr.dtype, self._chunk_bytes)
            data.create_array(k, shape=(0,) + arr.shape[1:], chunks=(chunk,) + arr.shape[1:], dtype=arr.dtype,
                              compressors=_compressor(arr.dtype))
            keys_meta[k] = {"shape": list(arr.shape[1:]), "dtype": str(arr.dtype)}
        self._group.attrs["keys"] = keys_meta
        return self._data_arrays()

    def append_episode(self, episode: Mapping[str, Any]) -> int:
        """Validate and append one episode; returns its index.

        Data rows are written before ``episode_ends`` grows, so an interruption never leaves an
        episode boundary that points at missing data.
        """
        arrays, length = validate_episode(episode)
        return self._append(arrays, np.array([length], dtype=np.int64))

    def append_episodes(self, data: Mapping[str, Any], episode_lengths: Any) -> int:
        """Append many episodes at once from concatenated arrays; returns the first new index.

        ``data`` maps keys to arrays of ``sum(episode_lengths)`` rows. Faster than one call per
        episode for converters that hold a whole dataset in memory.
        """
        lengths = np.asarray(episode_lengths, dtype=np.int64).reshape(-1)
        if lengths.size == 0:
            raise ValueError("append_episodes needs at least one episode length")
        if np.any(lengths <= 0):
            raise ValueError(f"episode lengths must be positive, got {lengths[lengths <= 0][:5].tolist()}")
        arrays, total = validate_episode(data)
        if total != int(lengths.sum()):
            raise ValueError(f"data arrays have {total} rows but episode lengths sum to {int(lengths.sum())}")
        return self._append(arrays, lengths)

    def _append(self, arrays: dict[str, np.ndarray], lengths: np.ndarray) -> int:
        self._require_writable()
        start = self.num_steps
        total = int(lengths.sum())
        # Every chunk is written, even all-zero ones, so a missing chunk file always means truncation.
        # (The setting is captured when an array object is opened, hence everything inside the block.)
        with zarr.config.set({"array.write_empty_chunks": True}):
            zarrays = self._ensure_arrays(arrays)
            ends_arr = self._group["meta/episode_ends"]
            first_index = int(ends_arr.shape[0])
            for k, arr in arrays.items():
                a = zarrays[k]
                rows = np.ascontiguousarray(arr.astype(a.dtype, copy=False))
                a.resize((start + total,) + tuple(a.shape[1:]))
                a[start:start + total] = rows
                if self._hashers is not None:
                    if k not in self._hashers:
                        self._hashers[k] = _array_hasher(k, np.dtype(a.dtype), tuple(a.shape[1:]))
                    self._hashers[k].update(rows.tobytes())
            new_ends = start + np.cumsum(lengths)
            ends_arr.resize((first_index + lengths.shape[0],))
            ends_arr[first_index:] = new_ends
        self._ends_cache = None
        return first_index

    def set_card(self, card: Mapping[str, Any]) -> None:
        """Set the data card (statistics, policy, seed, time, ...); written when the store closes."""
        self._require_writable()
        self._card = jsonable(dict(card))
        self._group.attrs["card"] = self._card

    def close(self) -> None:
        """Finish the store: record counts and checksum, write the card, rename onto the final path."""
        if self._closed:
            return
        if not self._writable:
            if self._zip_store is not None:
                self._zip_store.close()
            self._closed = True
            return
        if self.num_episodes == 0:
            raise ValueError(f"store {self._final_path} has no episodes; refusing to finish an empty store")
        if self._hashers is not None and set(self._hashers) == set(self._data_arrays()):
            hashers = dict(self._hashers)
            ends = self.episode_ends
            hashers["meta/episode_ends"] = _array_hasher("meta/episode_ends", np.dtype(np.int64), ())
            hashers["meta/episode_ends"].update(np.ascontiguousarray(ends).tobytes())
            checksum = _digest(hashers)
        else:
            checksum = self.checksum()
        self._group.attrs.update({"num_episodes": self.num_episodes, "num_steps": self.num_steps,
                                  "checksum": checksum})
        card = self.card
        _write_text_atomic(self.path / CARD_JSON, json.dumps(card, indent=2, sort_keys=True) + "\n")
        _write_text_atomic(self.path / CARD_MARKDOWN, render_card_markdown(self._final_path.name, self.attrs, card))
        final = self._final_path
        assert final is not None
        if final.exists():
            if not self._overwrite:
                raise FileExistsError(f"episode store {final} appeared while writing; the new store is left at "
                                      f"{self.path}")
            old = final.with_name(f".{final.name}.old-{os.getpid()}")
            os.replace(final, old)
            os.replace(self.path, final)
            shutil.rmtree(old) if old.is_dir() else old.unlink()
        else:
            os.replace(self.path, final)
        self.path = final
        self._group = zarr.open_group(final, mode="r")
        self._writable = False
        self._closed = True

    def discard(self) -> None:
        """Delete the partial store without finishing it."""
        if self._writable and not self._closed:
            self._closed = True
            shutil.rmtree(self.path, ignore_errors=True)

    def __enter__(self) -> EpisodeStore:
        return self

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        if exc_type is None:
            try:
                self.close()
            except BaseException:
                if not self._keep_partial_on_error:
                    self.discard()
                raise
        elif self._writable and not self._keep_partial_on_error:
            self.discard()
        elif not self._writable:
            self.close()

    def __repr__(self) -> str:
        mode = "writing" if self._writable and not self._closed else "read"
        return f"EpisodeStore({str(self.path)!r}, {mode}, episodes={self.num_episodes}, steps={self.num_steps})"


def _write_text_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)
