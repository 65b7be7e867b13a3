"""Data layer: Zarr episode store, importers, samplers, normalisers and LightningDataModules.

Names are imported lazily, so ``import dmzoo.data.store`` does not pull in Lightning.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "EpisodeStore": "dmzoo.data.store",
    "CANONICAL_KEYS": "dmzoo.data.store",
    "EpisodeData": "dmzoo.data.windows",
    "EpochBatchSampler": "dmzoo.data.windows",
    "batched_collate": "dmzoo.data.windows",
    "ChunkCachedArray": "dmzoo.data.chunk_cache",
    "SequenceDataset": "dmzoo.data.sequence",
    "TrajectoryDataset": "dmzoo.data.trajectory",
    "TransitionDataset": "dmzoo.data.transition",
    "GaussianNormalizer": "dmzoo.data.normalizers",
    "MinMaxNormalizer": "dmzoo.data.normalizers",
    "CDFNormalizer": "dmzoo.data.normalizers",
    "make_normalizer": "dmzoo.data.normalizers",
    "SequenceDataModule": "dmzoo.data.datamodule",
    "TrajectoryDataModule": "dmzoo.data.datamodule",
    "TransitionDataModule": "dmzoo.data.datamodule",
    "convert": "dmzoo.data.converters",
    "detect_format": "dmzoo.data.converters",
    "resolve_dataset": "dmzoo.data.tasks",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'dmzoo.data' has no attribute {name!r}")
    return getattr(importlib.import_module(module), name)
