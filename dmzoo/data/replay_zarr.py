"""Import a diffusion_policy ``ReplayBuffer`` zarr (PushT, Kitchen, converted Robomimic) into a store.

Those files already have the store's layout (``data/<key>`` + ``meta/episode_ends``, zarr v2,
folder or ``.zip``) and open directly with :meth:`EpisodeStore.open`. Importing re-chunks and
re-compresses them as zarr v3, validates every value, and adds the checksum, provenance and data
card. Keys are kept (PushT: ``state (T, 5)``, ``action (T, 2)``, ``keypoint (T, 9, 2)``,
``img (T, 96, 96, 3)`` uint8, ``n_contacts``); the DataModules map batch names onto them.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from dmzoo.data.card import statistics_card
from dmzoo.data.hdf5_utils import default_command
from dmzoo.data.store import EpisodeStore

# Episodes are copied in groups of about this many bytes, so image stores stream through memory.
_COPY_BYTES = 64 << 20


def import_replay_zarr(source: str | os.PathLike, out: str | os.PathLike, *, keys: Sequence[str] | None = None,
                       rename: Mapping[str, str] | None = None, env_id: str | None = None, overwrite: bool = False,
                       command: str | None = None) -> EpisodeStore:
    """Copy ``keys`` (default: all) of a ReplayBuffer zarr into a store at ``out``, renaming via ``rename``."""
    src = EpisodeStore.open(source)
    if src.num_episodes == 0:
        raise ValueError(f"{source}: the replay buffer holds no episodes")
    wanted = list(src.keys if keys is None else keys)
    missing = [k for k in wanted if k not in src.keys]
    if missing:
        raise ValueError(f"{source}: keys {missing} not found; available {src.keys}")
    rename = dict(rename or {})
    unknown = sorted(set(rename) - set(wanted))
    if unknown:
        raise ValueError(f"rename names keys {unknown} that are not imported ({wanted})")
    attrs = {"source": f"diffusion_policy_zarr:{Path(source).name}", "env_id": env_id or "",
             "command": command or default_command(), "source_format": "diffusion_policy_zarr",
             "source_attrs": {k: v for k, v in src.attrs.items() if isinstance(v, (str, int, float, bool))}}
    ends = src.episode_ends
    lengths = np.diff(ends, prepend=0)
    row_bytes = sum(int(np.prod(shape, dtype=np.int64)) * np.dtype(dt).itemsize
                    for k, (shape, dt) in src.shapes().items() if k in wanted)
    with EpisodeStore.create(out, attrs=attrs, overwrite=overwrite, keep_partial_on_error=False) as store:
        first = 0
        while first < lengths.size:
            last = first + 1
            while last < lengths.size and (ends[last] - (ends[first - 1] if first else 0)) * row_bytes < _COPY_BYTES:
                last += 1
            start, stop = int(ends[first - 1]) if first else 0, int(ends[last - 1])
            block = {rename.get(k, k): np.asarray(src.array(k)[start:stop]) for k in wanted}
            store.append_episodes(block, lengths[first:last])
            first = last
        summary = {k: np.asarray(src.array(k)[:]) for k in ("reward", "terminal", "truncated") if k in wanted}
        store.set_card(statistics_card(summary, lengths, source_format="diffusion_policy_zarr"))
    src.close()
    return EpisodeStore.open(out)
