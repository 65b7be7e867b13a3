"""Index arithmetic shared by the samplers: windows inside episodes, batched gathers, collation.

Every sampler works on an in-memory view of a store (:class:`EpisodeData`) and fetches whole
batches with one fancy-indexing gather per key (``__getitems__``), which is what keeps the loader
far ahead of training. Windows never cross an episode boundary: positions before the start or
after the end of an episode repeat its first/last row ("edge" padding) or are zeroed.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
import torch


class RowSource(Protocol):
    """Anything that returns rows for an integer index array: a numpy array or a chunk cache."""

    shape: tuple[int, ...]

    def __getitem__(self, index: Any) -> np.ndarray: ...


@dataclass
class EpisodeData:
    """Episodes held in memory: ``arrays[key]`` has ``episode_ends[-1]`` rows.

    ``arrays`` values are numpy arrays, or :class:`~dmzoo.data.chunk_cache.ChunkCachedArray` for
    image keys that stay on disk.
    """

    arrays: dict[str, Any]
    episode_ends: np.ndarray

    def __post_init__(self) -> None:
        self.episode_ends = np.asarray(self.episode_ends, dtype=np.int64)
        n = int(self.episode_ends[-1]) if self.episode_ends.size else 0
        for k, a in self.arrays.items():
            if a.shape[0] != n:
                raise ValueError(f"array {k!r} has {a.shape[0]} rows, episode_ends says {n}")

    @property
    def episode_starts(self) -> np.ndarray:
        return np.concatenate([[0], self.episode_ends[:-1]]).astype(np.int64)

    @property
    def episode_lengths(self) -> np.ndarray:
        return np.diff(self.episode_ends, prepend=0)

    @property
    def num_episodes(self) -> int:
        return int(self.episode_ends.shape[0])

    def step_episode(self) -> np.ndarray:
        """int64 (num_steps,) index of the episode each row belongs to."""
        return np.repeat(np.arange(self.num_episodes), self.episode_lengths)

    @classmethod
    def from_store(cls, store: Any, keys: Sequence[str] | None = None, lazy_keys: Sequence[str] = (),
                   cache_bytes: int = 256 << 20) -> EpisodeData:
        """Load ``keys`` of an :class:`~dmzoo.data.store.EpisodeStore` into memory.

        ``lazy_keys`` (images) stay on disk behind a decoded-chunk cache of ``cache_bytes`` each.
        """
        from dmzoo.data.chunk_cache import ChunkCachedArray

        wanted = list(store.keys if keys is None else keys)
        eager = [k for k in wanted if k not in lazy_keys]
        arrays: dict[str, Any] = store.load_memory(eager) if eager else {}
        for k in lazy_keys:
            arrays[k] = ChunkCachedArray(store.path, k, cache_bytes=cache_bytes)
        return cls(arrays=arrays, episode_ends=store.episode_ends)


def window_starts(lengths: np.ndarray, window: int, pad_before: int, pad_after: int) -> tuple[np.ndarray, np.ndarray]:
    """All window start offsets per episode, as ``(episode index, offset)`` arrays.

    A window of ``window`` rows at offset ``u`` covers episode rows ``u .. u + window - 1``;
    offsets run from ``-pad_before`` to ``length - window + pad_after`` (the diffusion_policy
    convention), so at most ``pad_before`` rows are padded at the start and ``pad_after`` at the
    end. Episodes too short for any window contribute none.
    """
    if window < 1:
        raise ValueError(f"window length must be >= 1, got {window}")
    if pad_before < 0 or pad_after < 0:
        raise ValueError(f"padding must be >= 0, got pad_before={pad_before}, pad_after={pad_after}")
    lengths = np.asarray(lengths, dtype=np.int64)
    counts = np.maximum(0, lengths - window + pad_after + pad_before + 1)
    episodes = np.repeat(np.arange(lengths.shape[0]), counts)
    # offset within each episode's run of windows, then shifted by -pad_before
    run_start = np.repeat(np.cumsum(counts) - counts, counts)
    offsets = np.arange(int(counts.sum()), dtype=np.int64) - run_start - pad_before
    return episodes, offsets


def take_rows(source: Any, rows: np.ndarray) -> np.ndarray:
    """``source[rows]`` for a 1-D index array (numpy arrays via the faster ``np.take``)."""
    return np.take(source, rows, axis=0) if isinstance(source, np.ndarray) else np.asarray(source[rows])


def gather_rows(source: Any, rows: np.ndarray) -> np.ndarray:
    """``source[rows]`` for an index array of any shape (one gather, then reshape)."""
    flat = rows.reshape(-1)
    # np.take is ~3x faster than fancy indexing for row gathers of in-memory arrays.
    out = np.take(source, flat, axis=0) if isinstance(source, np.ndarray) else np.asarray(source[flat])
    return out.reshape(rows.shape + tuple(out.shape[1:]))


def window_rows(starts: np.ndarray, ends: np.ndarray, offsets: np.ndarray, length: int) -> tuple[np.ndarray, np.ndarray]:
    """Row indices ``(B, length)`` of windows clipped to their episode, and the in-episode mask.

    ``starts``/``ends`` are each window's episode bounds (end exclusive), ``offsets`` the first
    row relative to the episode start. Clipping is what produces edge padding.
    """
    raw = (starts + offsets)[:, None] + np.arange(length)
    # minimum/maximum instead of np.clip with array bounds: half the time on (256, 32) windows
    rows = np.minimum(np.maximum(raw, starts[:, None]), (ends - 1)[:, None])
    return rows, rows == raw


def select_episodes(data: EpisodeData, episodes: Sequence[int] | np.ndarray | None) -> np.ndarray:
    """Validated sorted episode indices (all when ``None``)."""
    if episodes is None:
        return np.arange(data.num_episodes)
    idx = np.unique(np.asarray(episodes, dtype=np.int64))
    if idx.size and (idx[0] < 0 or idx[-1] >= data.num_episodes):
        raise ValueError(f"episode indices must be in [0, {data.num_episodes}), got {idx[0]}..{idx[-1]}")
    return idx


def batched_collate(batch: Any) -> Any:
    """DataLoader ``collate_fn`` for datasets whose ``__getitems__`` already returns a batch dict.

    Converts numpy arrays (also nested in dicts) into tensors without copying; falls back to
    torch's default collation for a list of single samples.
    """
    if isinstance(batch, Mapping):
        return {k: batched_collate(v) for k, v in batch.items()}
    if isinstance(batch, np.ndarray):
        return torch.from_numpy(np.ascontiguousarray(batch))
    if isinstance(batch, list):
        return torch.utils.data.default_collate(batch)
    return batch


def unbatch(batch: Mapping[str, Any], i: int) -> dict[str, Any]:
    """Row ``i`` of a batch dict (``__getitem__`` is ``__getitems__`` of one index)."""
    return {k: unbatch(v, i) if isinstance(v, Mapping) else v[i] for k, v in batch.items()}


class EpochBatchSampler(torch.utils.data.Sampler):
    """Yields whole batches of indices as numpy arrays (for ``DataLoader(batch_sampler=...)``).

    torch's ``BatchSampler`` builds a Python list of ints per batch, which costs about as much as
    gathering the batch itself; slicing a numpy permutation does not. Epoch ``e`` is shuffled with
    ``default_rng([seed, e])``, so a run is reproducible and every epoch differs.

    ``source`` is the dataset size, or a sampler whose indices are batched instead. The second
    form is what Lightning uses under DDP: it rebuilds the batch sampler as
    ``EpochBatchSampler(DistributedSampler(...), batch_size=..., drop_last=...)``, so each rank
    gets its own shard (shuffled by the distributed sampler, which Lightning re-seeds each epoch).
    """

    def __init__(self, source: int | torch.utils.data.Sampler, batch_size: int, *, shuffle: bool = True,
                 drop_last: bool = False, seed: int = 0) -> None:
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        if isinstance(source, (int, np.integer)):
            self.sampler: torch.utils.data.Sampler | None = None
            self.num_samples = int(source)
        else:
            self.sampler = source
            self.num_samples = len(source)  # type: ignore[arg-type]
        self.batch_size = int(batch_size)
        self.shuffle = shuffle
        # Dropping the last partial batch would leave nothing of a dataset smaller than one batch.
        self.drop_last = drop_last and self.num_samples >= self.batch_size
        self.seed = int(seed)
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        """Called by Lightning at every epoch; forwarded to a wrapped (distributed) sampler."""
        self.epoch = int(epoch)
        if self.sampler is not None and hasattr(self.sampler, "set_epoch"):
            self.sampler.set_epoch(epoch)

    def __len__(self) -> int:
        full, rest = divmod(self.num_samples, self.batch_size)
        return full if self.drop_last or rest == 0 else full + 1

    def __iter__(self):
        if self.sampler is not None:
            order = np.fromiter(iter(self.sampler), dtype=np.int64, count=self.num_samples)
        elif self.shuffle:
            order = np.random.default_rng([self.seed, self.epoch]).permutation(self.num_samples)
        else:
            order = np.arange(self.num_samples)
        self.epoch += 1
        for b in range(len(self)):
            yield order[b * self.batch_size:(b + 1) * self.batch_size]
