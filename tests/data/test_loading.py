"""Loading machinery: the chunk cache for on-disk image keys and the numpy batch sampler (incl. DDP)."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

from dmzoo.data.chunk_cache import ChunkCachedArray
from dmzoo.data.store import EpisodeStore
from dmzoo.data.windows import EpochBatchSampler


@pytest.fixture
def image_store(tmp_path):
    rng = np.random.default_rng(0)
    img = rng.integers(0, 255, (100, 16, 16, 3), dtype=np.uint8)
    # image arrays are chunked at a quarter of chunk_bytes: 10 rows per chunk here
    with EpisodeStore.create(tmp_path / "img.zarr", chunk_bytes=4 * 16 * 16 * 3 * 10) as st:
        st.append_episodes({"img": img, "action": np.zeros((100, 2), np.float32)}, [40, 60])
    return tmp_path / "img.zarr", img


def test_rows_match_and_chunks_are_reused(image_store):
    path, img = image_store
    arr = ChunkCachedArray(path, "img", cache_bytes=1 << 20)
    assert arr.chunk_rows == 10 and arr.shape == img.shape
    idx = np.array([[3, 4, 5], [95, 99, 0]])
    np.testing.assert_array_equal(arr[idx], img[idx])
    np.testing.assert_array_equal(arr[7], img[7])
    np.testing.assert_array_equal(arr[10:25], img[10:25])
    misses = arr.misses
    np.testing.assert_array_equal(arr[[4, 5, 6]], img[[4, 5, 6]])
    assert arr.misses == misses and arr.hits > 0  # chunk 0 came from the cache
    with pytest.raises(IndexError):
        arr[[100]]


def test_eviction_keeps_memory_bounded(image_store):
    path, img = image_store
    chunk_bytes = 10 * 16 * 16 * 3
    arr = ChunkCachedArray(path, "img", cache_bytes=2 * chunk_bytes)
    for c in range(10):
        np.testing.assert_array_equal(arr[[c * 10]], img[[c * 10]])
    assert len(arr._cache) == 2 and arr._cached_bytes <= 2 * chunk_bytes
    arr[[0]]
    assert arr.misses == 11  # chunk 0 had been evicted


def test_pickles_without_open_handles(image_store):
    path, img = image_store
    arr = ChunkCachedArray(path, "img")
    arr[[1, 2]]
    clone = pickle.loads(pickle.dumps(arr))
    assert clone._array is None and len(clone._cache) == 0
    np.testing.assert_array_equal(clone[[50]], img[[50]])


def test_epoch_batch_sampler():
    s = EpochBatchSampler(10, 4, shuffle=True, seed=3)
    first = list(s)
    assert [len(b) for b in first] == [4, 4, 2] and len(s) == 3
    assert sorted(np.concatenate(first).tolist()) == list(range(10))
    second = list(s)
    assert not all(np.array_equal(a, b) for a, b in zip(first, second))  # each epoch reshuffles
    again = EpochBatchSampler(10, 4, shuffle=True, seed=3)
    assert all(np.array_equal(a, b) for a, b in zip(list(again), first))  # same seed, same order
    dropped = EpochBatchSampler(10, 4, drop_last=True)
    assert len(dropped) == 2 and len(list(dropped)) == 2
    assert len(EpochBatchSampler(3, 4, drop_last=True)) == 1  # never drop a whole small dataset
    assert np.array_equal(np.concatenate(list(EpochBatchSampler(5, 2, shuffle=False))), np.arange(5))


def test_lightning_injects_distributed_sampler():
    """Under DDP Lightning rebuilds the loader with a DistributedSampler per rank: shards must partition."""
    import torch
    from lightning.pytorch.utilities.data import _update_dataloader
    from torch.utils.data import DistributedSampler

    from dmzoo.data.windows import batched_collate

    class Rows(torch.utils.data.Dataset):
        def __len__(self):
            return 50

        def __getitems__(self, idx):
            return {"i": np.asarray(idx)}

    ds = Rows()
    loader = torch.utils.data.DataLoader(ds, batch_sampler=EpochBatchSampler(len(ds), 8), collate_fn=batched_collate)
    seen = []
    for rank in (0, 1):
        dist = DistributedSampler(ds, num_replicas=2, rank=rank, shuffle=True, seed=0)
        shard = _update_dataloader(loader, dist)
        assert isinstance(shard.batch_sampler, EpochBatchSampler) and shard.batch_sampler.sampler is dist
        shard.batch_sampler.set_epoch(1)
        batches = [b["i"].numpy() for b in shard]
        assert all(len(b) <= 8 for b in batches)
        seen.append(np.concatenate(batches))
    assert len(seen[0]) == len(seen[1]) == 25
    assert sorted(np.concatenate(seen).tolist()) == list(range(50))
