"""LightningDataModules over episode stores: policies, planners and transition-based methods.

Each module opens a store (by path or dataset name, see :mod:`dmzoo.data.tasks`), loads its
low-dimensional keys into memory once, keeps image keys on disk behind a chunk cache, splits the
episodes into train / validation with a seeded permutation, and serves whole batches through the
samplers' ``__getitems__``. Loaders are seeded (shuffling order is reproducible) and work with
``num_workers > 0``: the datasets hold numpy arrays and store paths, never open Zarr handles.
Under DDP Lightning injects a ``DistributedSampler`` into the batch sampler, so every rank
draws its own shard (:class:`~dmzoo.data.windows.EpochBatchSampler`).

Normalisers are fitted on the training episodes only (:meth:`EpisodeDataModule.normalizer`); the
algorithm keeps them as buffers, so checkpoints are self-contained.
"""

from __future__ import annotations

import os
import re
from collections.abc import Mapping, Sequence
from typing import Any

import lightning as L
import numpy as np
import torch

from dmzoo.data.normalizers import Normalizer, make_normalizer
from dmzoo.data.sequence import SequenceDataset
from dmzoo.data.store import EpisodeStore
from dmzoo.data.tasks import resolve_dataset
from dmzoo.data.trajectory import TrajectoryDataset
from dmzoo.data.transition import TransitionDataset
from dmzoo.data.windows import EpochBatchSampler, EpisodeData, batched_collate


_KEY_SPEC = re.compile(r"^(?P<key>[\w./-]+?)(?:\[(?P<start>-?\d*):(?P<stop>-?\d*)\])?$")


def parse_key_spec(spec: str) -> tuple[str, slice]:
    """``"state[:2]"`` -> ``("state", slice(None, 2))``: a store key and a column slice of its flattened rows."""
    m = _KEY_SPEC.match(spec)
    if m is None:
        raise ValueError(f"key spec {spec!r} must look like 'key' or 'key[start:stop]'")
    start, stop = m.group("start"), m.group("stop")
    return m.group("key"), slice(int(start) if start else None, int(stop) if stop else None)


def split_episodes(num_episodes: int, val_fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Seeded train / validation split of episode indices (validation gets >= 1 when asked for)."""
    if not 0.0 <= val_fraction < 1.0:
        raise ValueError(f"val_fraction must be in [0, 1), got {val_fraction}")
    order = np.random.default_rng(seed).permutation(num_episodes)
    n_val = int(round(val_fraction * num_episodes))
    if val_fraction > 0 and num_episodes > 1:
        n_val = min(max(n_val, 1), num_episodes - 1)
    return np.sort(order[n_val:]), np.sort(order[:n_val])


class EpisodeDataModule(L.LightningDataModule):
    """Shared loading, splitting and loader construction; subclasses build the dataset.

    Args:
        dataset: store path or dataset name.
        batch_size / val_batch_size: loader batch sizes (validation defaults to ``batch_size``).
        val_fraction: share of episodes held out for validation (split by episode, never by step).
        seed: seeds the split and the training loader's shuffling.
        num_workers: loader worker processes (each reopens image stores by path).
        key_map: batch name -> store key (e.g. ``{"obs": "state"}`` for diffusion_policy files).
        lazy_keys: store keys left on disk behind a decoded-chunk cache (images).
        cache_bytes: chunk-cache size per lazy key and process.
        concat_keys: batch name -> store key specs concatenated (flattened per step) into a new key,
            e.g. ``{"obs": ["keypoint", "state[:2]"]}`` for diffusion_policy's 20-dim PushT observation.
        max_episodes: use only the first N episodes of the store (quick experiments, tests).
        data_root: root for dataset names (default: ``$DMZOO_DATA_DIR``).
    """

    def __init__(self, dataset: str | os.PathLike, *, batch_size: int = 256, val_batch_size: int | None = None,
                 val_fraction: float = 0.0, seed: int = 0, num_workers: int = 0, pin_memory: bool = False,
                 drop_last: bool = True, key_map: Mapping[str, str] | None = None, lazy_keys: Sequence[str] = (),
                 cache_bytes: int = 256 << 20, concat_keys: Mapping[str, Sequence[str]] | None = None,
                 max_episodes: int | None = None,
                 data_root: str | os.PathLike | None = None) -> None:
        super().__init__()
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        if num_workers < 0:
            raise ValueError(f"num_workers must be >= 0, got {num_workers}")
        self.path = resolve_dataset(dataset, data_root)
        self.batch_size = int(batch_size)
        self.val_batch_size = int(val_batch_size or batch_size)
        self.val_fraction = float(val_fraction)
        self.seed = int(seed)
        self.num_workers = int(num_workers)
        self.pin_memory = bool(pin_memory)
        self.drop_last = bool(drop_last)
        self.key_map = dict(key_map or {})
        self.lazy_keys = tuple(lazy_keys)
        self.concat_keys = {name: [parse_key_spec(spec) for spec in specs] for name, specs in (concat_keys or {}).items()}
        clash = sorted(set(self.concat_keys) & set(self.key_map))
        if clash:
            raise ValueError(f"batch names {clash} are given both in key_map and concat_keys")
        self.cache_bytes = int(cache_bytes)
        self.max_episodes = max_episodes
        self.data: EpisodeData | None = None
        self.store_attrs: dict[str, Any] = {}
        self.train_episodes = np.zeros(0, dtype=np.int64)
        self.val_episodes = np.zeros(0, dtype=np.int64)
        self.train_dataset: torch.utils.data.Dataset | None = None
        self.val_dataset: torch.utils.data.Dataset | None = None

    # Subclasses: the batch names they need, and how to build a dataset over some episodes.
    def required_names(self) -> list[str]:
        raise NotImplementedError

    def optional_names(self) -> list[str]:
        return []

    def make_dataset(self, data: EpisodeData, episodes: np.ndarray) -> torch.utils.data.Dataset:
        raise NotImplementedError

    def store_key(self, name: str) -> str:
        return name if name in self.concat_keys else self.key_map.get(name, name)

    def _load_keys(self, names: list[str]) -> list[str]:
        keys: list[str] = []
        for name in names:
            keys += [k for k, _ in self.concat_keys[name]] if name in self.concat_keys else [self.store_key(name)]
        return keys

    def setup(self, stage: str | None = None) -> None:
        if self.data is not None:
            return
        store = EpisodeStore.open(self.path)
        self.store_attrs = store.attrs
        available = set(store.keys)
        keys = self._load_keys(self.required_names())
        missing = [k for k in keys if k not in available]
        if missing:
            raise KeyError(f"store {self.path} lacks keys {missing} (has {sorted(available)}); "
                           "pass key_map to map batch names onto its keys")
        keys += [k for k in self._load_keys(self.optional_names()) if k in available]
        keys = list(dict.fromkeys(keys))
        data = EpisodeData.from_store(store, keys=keys, lazy_keys=[k for k in keys if k in self.lazy_keys],
                                      cache_bytes=self.cache_bytes)
        store.close()
        for name, parts in self.concat_keys.items():
            if any(k in self.lazy_keys for k, _ in parts):
                raise ValueError(f"concat_keys[{name!r}] uses a lazy (on-disk) key; concatenate low-dim keys only")
            n_rows = int(data.episode_ends[-1])
            data.arrays[name] = np.concatenate(
                [np.asarray(data.arrays[k]).reshape(n_rows, -1)[:, cols].astype(np.float32) for k, cols in parts], axis=1)
        n = data.num_episodes if self.max_episodes is None else min(int(self.max_episodes), data.num_episodes)
        if n < 1:
            raise ValueError(f"store {self.path} has no episodes")
        train, val = split_episodes(n, self.val_fraction, self.seed)
        self.data, self.train_episodes, self.val_episodes = data, train, val
        self.train_dataset = self.make_dataset(data, train)
        if len(self.train_dataset) == 0:
            raise ValueError(f"no training samples in {self.path}: episodes too short for the requested windows")
        self.val_dataset = self.make_dataset(data, val) if val.size else None

    def _loader(self, dataset: torch.utils.data.Dataset, batch_size: int, shuffle: bool) -> torch.utils.data.DataLoader:
        sampler = EpochBatchSampler(len(dataset), batch_size, shuffle=shuffle, drop_last=self.drop_last and shuffle,
                                    seed=self.seed)
        return torch.utils.data.DataLoader(dataset, batch_sampler=sampler, num_workers=self.num_workers,
                                           collate_fn=batched_collate, pin_memory=self.pin_memory,
                                           persistent_workers=self.num_workers > 0)

    def train_dataloader(self) -> torch.utils.data.DataLoader:
        if self.train_dataset is None:
            self.setup("fit")
        assert self.train_dataset is not None
        return self._loader(self.train_dataset, self.batch_size, shuffle=True)

    def val_dataloader(self) -> torch.utils.data.DataLoader | list:
        if self.data is None:
            self.setup("validate")
        if self.val_dataset is None:
            return []
        return self._loader(self.val_dataset, self.val_batch_size, shuffle=False)

    def training_rows(self, name: str) -> np.ndarray:
        """All rows of batch key ``name`` that belong to training episodes (for fitting statistics)."""
        if self.data is None:
            self.setup("fit")
        assert self.data is not None
        key = self.store_key(name)
        if key not in self.data.arrays:
            raise KeyError(f"batch key {name!r} -> store key {key!r} is not loaded")
        mask = np.isin(self.data.step_episode(), self.train_episodes)
        return np.asarray(self.data.arrays[key][np.nonzero(mask)[0]])

    def normalizer(self, name: str, kind: str = "gaussian", **kwargs: Any) -> Normalizer:
        """A normaliser of ``kind`` fitted on the training rows of ``name`` (see :func:`make_normalizer`)."""
        rows = self.training_rows(name)
        return make_normalizer(kind, rows.reshape(rows.shape[0], -1) if rows.ndim == 1 else rows, **kwargs)

    def dims(self) -> dict[str, tuple[int, ...]]:
        """Per-step shape of every loaded batch key."""
        if self.data is None:
            self.setup("fit")
        assert self.data is not None
        inverse = {v: k for k, v in self.key_map.items()}
        return {inverse.get(k, k): tuple(a.shape[1:]) for k, a in self.data.arrays.items()}


class SequenceDataModule(EpisodeDataModule):
    """Windows for diffusion policies (see :class:`~dmzoo.data.sequence.SequenceDataset`)."""

    def __init__(self, dataset: str | os.PathLike, *, horizon: int = 16, obs_horizon: int = 2,
                 action_horizon: int = 8, obs_keys: Sequence[str] = ("obs",), action_keys: Sequence[str] = ("action",),
                 **common: Any) -> None:
        super().__init__(dataset, **common)
        self.horizon, self.obs_horizon, self.action_horizon = int(horizon), int(obs_horizon), int(action_horizon)
        self.obs_keys, self.action_keys = list(obs_keys), list(action_keys)

    def required_names(self) -> list[str]:
        return self.obs_keys + self.action_keys

    def make_dataset(self, data: EpisodeData, episodes: np.ndarray) -> SequenceDataset:
        return SequenceDataset(data, horizon=self.horizon, obs_horizon=self.obs_horizon,
                               action_horizon=self.action_horizon, obs_keys=self.obs_keys,
                               action_keys=self.action_keys, key_map=self.key_map, episodes=episodes)


class TrajectoryDataModule(EpisodeDataModule):
    """Segments with values for planners (see :class:`~dmzoo.data.trajectory.TrajectoryDataset`)."""

    def __init__(self, dataset: str | os.PathLike, *, horizon: int = 32, keys: Sequence[str] = ("obs", "action"),
                 discount: float = 0.99, terminal_penalty: float = -100.0, padding: str = "zero",
                 **common: Any) -> None:
        super().__init__(dataset, **common)
        self.horizon, self.keys = int(horizon), list(keys)
        self.discount, self.terminal_penalty, self.padding = float(discount), float(terminal_penalty), padding

    def required_names(self) -> list[str]:
        return self.keys

    def optional_names(self) -> list[str]:
        return ["reward", "terminal"]

    def make_dataset(self, data: EpisodeData, episodes: np.ndarray) -> TrajectoryDataset:
        return TrajectoryDataset(data, horizon=self.horizon, keys=self.keys, key_map=self.key_map,
                                 discount=self.discount, terminal_penalty=self.terminal_penalty, padding=self.padding,
                                 reward_key=self.store_key("reward"), terminal_key=self.store_key("terminal"),
                                 episodes=episodes)


class TransitionDataModule(EpisodeDataModule):
    """``(s, a, r, s', terminal)`` batches (see :class:`~dmzoo.data.transition.TransitionDataset`)."""

    def __init__(self, dataset: str | os.PathLike, *, reward_normalization: str | None = None,
                 max_episode_steps: int = 1000, reward_scale: float = 1.0, reward_shift: float = 0.0,
                 **common: Any) -> None:
        super().__init__(dataset, **common)
        self.reward_normalization = reward_normalization
        self.max_episode_steps = int(max_episode_steps)
        self.reward_scale, self.reward_shift = float(reward_scale), float(reward_shift)

    def required_names(self) -> list[str]:
        return ["obs", "action", "reward"]

    def optional_names(self) -> list[str]:
        return ["terminal", "next_obs"]

    def make_dataset(self, data: EpisodeData, episodes: np.ndarray) -> TransitionDataset:
        train = self.train_dataset if isinstance(self.train_dataset, TransitionDataset) else None
        return TransitionDataset(data, obs_key=self.store_key("obs"), action_key=self.store_key("action"),
                                 reward_key=self.store_key("reward"), terminal_key=self.store_key("terminal"),
                                 next_obs_key=self.store_key("next_obs"),
                                 reward_normalization=self.reward_normalization,
                                 max_episode_steps=self.max_episode_steps, reward_scale=self.reward_scale,
                                 reward_shift=self.reward_shift, episodes=episodes,
                                 reward_stats=train.reward_stats if train is not None else None)
