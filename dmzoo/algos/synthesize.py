"""Upsample a transition dataset with a trained synthesizer (SynthER) into a new episode store.

    dmzoo synthesize model=hopper-medium-replay-synther dataset=hopper_medium_replay size=1000000 \
        out=hopper_medium_replay_synther mix=synthetic

The new store has the source's keys, dtypes and per-step shapes (plus ``next_obs`` if the source
lacks it) and ``size`` transitions, so every transition-based algorithm trains on it by name or
path (:class:`~dmzoo.data.datamodule.TransitionDataModule`):

* ``mix="synthetic"``: ``size`` synthetic transitions only (the paper's offline setting);
* ``mix="augmented"``: the source's episodes unchanged, then ``size - len(source)`` synthetic ones.

Synthetic transitions are independent draws, so each is stored as an episode of one step with its
synthesised ``next_obs`` (a ``TransitionDataset`` over a store with ``next_obs`` reads ``s'`` from
that key, never from the next row) and ``truncated = False``. Episode statistics over one-step
episodes (``reward_normalization="returns_range"``) therefore see per-transition "returns"; the
source's reward statistics are recorded in the data card (``source_reward_statistics``) for
algorithms that need the source's scale.

The store is written to a hidden partial folder and renamed into place when complete; its data
card records the source store (and checksum), the synthesizer and the sampling options.
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from dmzoo.data.store import EpisodeStore
from dmzoo.data.tasks import dataset_root, resolve_dataset

from .synther import FIELDS, progress_bar

MIXES = ("synthetic", "augmented")
# keys a synthesizer fills; "truncated" is False for every synthetic step
_SYNTHESIZED = set(FIELDS) | {"truncated"}
_REQUIRED = ("obs", "action", "reward")
_CHUNK_ROWS = 200_000  # real rows copied per write


def load_synthesizer(model: Any) -> Any:
    """``model`` itself when it has ``synthesize``, else the module exported in a run or export folder."""
    if hasattr(model, "synthesize"):
        return model
    from .loading import load_model

    module, config = load_model(model)
    if not hasattr(module, "synthesize"):
        raise ValueError(f"model {model} is a {config.get('algorithm')!r} checkpoint, not a data synthesizer "
                         "(it has no synthesize())")
    return module


def output_path(out: str | os.PathLike) -> Path:
    """Where ``out`` is written: a bare name (no folder, no ``.zarr``) goes into the dataset root."""
    text = os.fspath(out)
    if not text:
        raise ValueError("out must name a dataset or a store path, got ''")
    if os.sep not in text and "/" not in text and not text.endswith((".zarr", ".zip")):
        return dataset_root() / f"{text}.zarr"
    return Path(text).expanduser()


def _source_layout(store: EpisodeStore, module: Any,
                   drop_keys: Sequence[str]) -> dict[str, tuple[tuple[int, ...], str]]:
    """The output's ``key -> (per-step shape, dtype)``, after checking the source fits the synthesizer."""
    shapes = store.shapes()
    missing = [k for k in _REQUIRED if k not in shapes]
    if missing:
        raise ValueError(f"source store {store.path} lacks {missing}; a transition store has {list(_REQUIRED)}")
    unknown_drop = sorted(set(drop_keys) - set(shapes))
    if unknown_drop:
        raise ValueError(f"drop_keys {unknown_drop} are not keys of {store.path}; it has {sorted(shapes)}")
    bad_drop = sorted(set(drop_keys) & set(_REQUIRED))
    if bad_drop:
        raise ValueError(f"drop_keys {bad_drop} cannot be dropped: a transition store needs {list(_REQUIRED)}")
    layout = {k: v for k, v in shapes.items() if k not in drop_keys}
    extra = sorted(set(layout) - _SYNTHESIZED)
    if extra:
        raise ValueError(f"source keys {extra} of {store.path} cannot be synthesised (SynthER generates "
                         f"{sorted(_SYNTHESIZED)}); pass drop_keys={extra} to leave them out")
    for key, dim in (("obs", module.obs_dim), ("action", module.action_dim)):
        if int(np.prod(layout[key][0])) != dim:
            raise ValueError(f"source {key} has per-step shape {layout[key][0]}, the synthesizer was trained "
                             f"on {dim} numbers per step")
    if "next_obs" in layout and layout["next_obs"][0] != layout["obs"][0]:
        raise ValueError(f"source next_obs shape {layout['next_obs'][0]} differs from obs {layout['obs'][0]}")
    layout.setdefault("next_obs", layout["obs"])  # s' must be stored for one-step episodes
    return layout


def _cast(rows: Mapping[str, np.ndarray], layout: Mapping[str, tuple[tuple[int, ...], str]]) -> dict[str, np.ndarray]:
    """Rows of every output key with the source's dtype and per-step shape."""
    n = next(iter(rows.values())).shape[0]
    out = {}
    for key, (shape, dtype) in layout.items():
        value = rows[key] if key in rows else np.zeros(n, dtype=bool)  # "truncated" of synthetic rows
        out[key] = np.asarray(value).reshape((n,) + tuple(shape)).astype(dtype, copy=False)
    return out


def real_transitions(store: EpisodeStore, keys: Sequence[str]) -> Iterator[tuple[dict[str, np.ndarray], np.ndarray]]:
    """The source's episodes as ``(arrays, episode_lengths)`` chunks, each row with its ``next_obs``.

    A store without ``next_obs`` gets the next row of ``obs``; an episode's last step takes
    ``s' = s`` when terminal and is dropped when truncated (it has no successor), as
    :class:`~dmzoo.data.transition.TransitionDataset` does.
    """
    ends = store.episode_ends
    starts = np.concatenate([[0], ends[:-1]])
    has_next = "next_obs" in store.keys
    read = [k for k in keys if k != "next_obs" or has_next]
    first = 0
    while first < ends.size:
        # whole episodes, about _CHUNK_ROWS rows at a time
        last = int(np.searchsorted(ends, starts[first] + _CHUNK_ROWS, side="right"))
        last = max(last, first + 1)
        lo, hi = int(starts[first]), int(ends[last - 1])
        arrays = {k: np.asarray(store.array(k)[lo:hi]) for k in read}
        lengths = ends[first:last] - starts[first:last]
        if not has_next:
            obs = arrays["obs"]
            is_last = np.zeros(hi - lo, dtype=bool)
            is_last[np.cumsum(lengths) - 1] = True
            terminal = (arrays["terminal"].astype(bool) if "terminal" in arrays else np.zeros(hi - lo, dtype=bool))
            nxt = np.where(is_last, np.arange(hi - lo), np.minimum(np.arange(hi - lo) + 1, hi - lo - 1))
            arrays["next_obs"] = obs[nxt]
            keep = ~is_last | terminal
            episode_of_row = np.repeat(np.arange(lengths.size), lengths)
            lengths = np.bincount(episode_of_row[keep], minlength=lengths.size)
            arrays = {k: v[keep] for k, v in arrays.items()}
            lengths = lengths[lengths > 0]
        if lengths.size:
            yield arrays, lengths
        first = last


class _RunningStats:
    """Reward mean / std and terminal count over streamed synthetic chunks (for the data card)."""

    def __init__(self) -> None:
        self.n, self.total, self.squares, self.terminals = 0, 0.0, 0.0, 0

    def add(self, part: Mapping[str, np.ndarray]) -> None:
        r = np.asarray(part["reward"], dtype=np.float64)
        self.n += r.size
        self.total += float(r.sum())
        self.squares += float((r * r).sum())
        self.terminals += int(np.asarray(part["terminal"]).sum())

    def card(self) -> dict[str, Any]:
        mean = self.total / max(self.n, 1)
        return {"synthetic_reward_mean": mean,
                "synthetic_reward_std": float(np.sqrt(max(self.squares / max(self.n, 1) - mean * mean, 0.0))),
                "synthetic_terminal_rate": self.terminals / max(self.n, 1)}


def _source_reward_statistics(store: EpisodeStore) -> dict[str, float]:
    rewards = np.asarray(store.array("reward")[:], dtype=np.float64).reshape(-1)
    starts = np.concatenate([[0], store.episode_ends[:-1]])
    returns = np.add.reduceat(rewards, starts)
    return {"mean": float(rewards.mean()), "std": float(rewards.std()), "min_return": float(returns.min()),
            "max_return": float(returns.max())}


def _model_reference(module: Any, model: Any) -> dict[str, Any]:
    ref: dict[str, Any] = {"algorithm": getattr(module, "algorithm_name", type(module).__name__)}
    entry = getattr(module, "zoo_entry", None)
    if isinstance(entry, Mapping):
        ref.update({k: entry[k] for k in ("name", "revision", "source") if k in entry})
    elif not hasattr(model, "synthesize"):
        ref["path"] = str(model)
    if hasattr(module, "config_params"):
        ref["params"] = module.config_params()
    return ref


def upsample_dataset(module_or_export: Any, source_dataset: str | os.PathLike, out_path: str | os.PathLike,
                     size: int, mix: str = "synthetic", *, solver: str | None = None, steps: int | None = None,
                     temperature: float | None = None, clip_to_data: bool | None = None, seed: int = 0,
                     batch_size: int | None = None, drop_keys: Sequence[str] = (), overwrite: bool = False,
                     data_root: str | os.PathLike | None = None, progress: bool = False,
                     command: str | None = None) -> Path:
    """Write a new episode store of ``size`` transitions synthesised from (and like) ``source_dataset``.

    Args:
        module_or_export: a synthesizer module (``synthesize()``), or a run / export folder of one.
        source_dataset: the dataset the synthesizer was trained on (name or store path): it gives
            the keys, dtypes and shapes, and with ``mix="augmented"`` the real transitions.
        out_path: the new store (a bare name goes into the dataset root, see :func:`output_path`).
        size: transitions in the new store (``mix="augmented"``: real ones included).
        mix: ``"synthetic"`` or ``"augmented"`` (see the module docstring).
        solver / steps / temperature / clip_to_data: sampling options (the module's defaults otherwise).
        seed: seeds the synthesis, so the same call writes the same store.
        batch_size: transitions per solver call.
        drop_keys: source keys to leave out (keys a synthesizer cannot fill, such as ``info/...``).
        overwrite: replace an existing store at ``out_path``.
        progress: show a progress bar.
        command: the command line recorded in the store's metadata.
    Returns the path of the finished store.
    """
    if mix not in MIXES:
        raise ValueError(f"mix must be one of {MIXES}, got {mix!r}")
    if not isinstance(size, (int, np.integer)) or isinstance(size, bool) or size < 1:
        raise ValueError(f"size must be a positive int (transitions in the new store), got {size!r}")
    size = int(size)
    source_path = resolve_dataset(source_dataset, data_root)
    out = output_path(out_path)
    if out.resolve() == source_path.resolve():
        raise ValueError(f"out={out} is the source store itself; write the upsampled data to a new path")
    if out.exists() and not overwrite:
        raise FileExistsError(f"{out} already exists; pass overwrite=True (overwrite=true) to replace it")
    out.parent.mkdir(parents=True, exist_ok=True)
    module = load_synthesizer(module_or_export)
    source = EpisodeStore.open(source_path)
    layout = _source_layout(source, module, drop_keys)
    real_steps = source.num_steps if mix == "augmented" else 0
    if mix == "augmented" and size <= real_steps:
        raise ValueError(f"size={size} must exceed the source's {real_steps} transitions for mix='augmented' "
                         "(size counts real and synthetic transitions together)")
    n_synthetic = size - real_steps
    source_card = source.card
    sampling = dict(module.sampling_defaults)
    sampling.update({k: v for k, v in (("solver", solver), ("steps", steps), ("temperature", temperature),
                                       ("clip_to_data", clip_to_data)) if v is not None})
    generator = torch.Generator().manual_seed(int(seed))
    stats = _RunningStats()
    written_real = 0
    t0 = time.perf_counter()
    attrs = {"source": f"synthesized by {getattr(module, 'algorithm_name', 'a synthesizer')} from {source_path.name}",
             "command": command or f"upsample_dataset(size={size}, mix={mix!r})"}
    if source.attrs.get("env_id"):
        attrs["env_id"] = source.attrs["env_id"]
    with EpisodeStore.create(out, attrs=attrs, overwrite=overwrite, keep_partial_on_error=False) as store:
        if mix == "augmented":
            for arrays, lengths in real_transitions(source, list(layout)):
                store.append_episodes(_cast(arrays, layout), lengths)
                written_real += int(lengths.sum())
            n_synthetic = size - written_real  # rows without a successor may have been dropped
        chunks = module.iter_synthesize(n_synthetic, solver=sampling["solver"], steps=int(sampling["steps"]),
                                        temperature=float(sampling["temperature"]),
                                        clip_to_data=bool(sampling.get("clip_to_data", True)),
                                        generator=generator, batch_size=batch_size)
        with progress_bar(n_synthetic, progress) as bar:
            for part in chunks:
                n = part["obs"].shape[0]
                stats.add(part)
                store.append_episodes(_cast(part, layout), np.ones(n, dtype=np.int64))
                bar.update(n)
        card = {
            "dataset": out.name.removesuffix(".zarr"), "kind": mix, "env_id": source_card.get("env_id"),
            "policy": f"SynthER samples ({sampling['solver']}, {sampling['steps']} steps)"
                      + (" appended to the source's episodes" if mix == "augmented" else ""),
            "steps": written_real + n_synthetic, "episodes": store.num_episodes,
            "synthetic_steps": n_synthetic, "real_steps": written_real, "synthetic_episode_length": 1,
            "source_dataset": str(source_dataset), "source_store": str(source_path),
            "source_checksum": (source.attrs.get("checksum") or {}).get("total"),
            "source_steps": source.num_steps, "source_episodes": source.num_episodes,
            "source_reward_statistics": _source_reward_statistics(source),
            "synthesizer": _model_reference(module, module_or_export),
            "sampling": {**sampling, "seed": int(seed)}, "dropped_keys": sorted(drop_keys),
            "seed": int(seed), "wall_time_s": time.perf_counter() - t0, **stats.card(),
        }
        store.set_card({k: v for k, v in card.items() if v is not None})
    source.close()
    return out


USAGE = ("usage: dmzoo synthesize model=EXPORT_DIR|ZOO_NAME|hf://ORG/NAME dataset=SOURCE size=N out=NAME_OR_PATH "
         "[mix=synthetic|augmented] [solver=ddim] [steps=128] [temperature=1.0] [clip_to_data=true] [seed=0] "
         "[batch_size=N] [drop_keys=[..]] [overwrite=false] [data_root=DIR] [progress=true] [torch_threads=N]")


def main(argv: list[str] | None = None) -> int:
    """``dmzoo synthesize key=value ...``: upsample a dataset with a trained synthesizer; returns the exit status."""
    from dmzoo.zoo.overrides import REQUIRED, parse_overrides

    args = list(sys.argv[1:] if argv is None else argv)
    if not args or args[0] in ("-h", "--help"):
        print(USAGE)
        return 0 if args else 2
    schema = {"model": REQUIRED, "dataset": REQUIRED, "size": REQUIRED, "out": REQUIRED, "mix": "synthetic",
              "solver": None, "steps": None, "temperature": None, "clip_to_data": None, "seed": 0,
              "batch_size": None, "drop_keys": [], "overwrite": False, "data_root": None, "progress": True,
              "torch_threads": None}
    try:
        opts = parse_overrides(args, schema, "synthesize")
        for key in ("size", "steps", "seed", "batch_size", "torch_threads"):
            value = opts[key]
            if value is not None and (not isinstance(value, int) or isinstance(value, bool)):
                raise ValueError(f"{key}={value!r}: expected an integer")
        if opts["torch_threads"]:
            torch.set_num_threads(int(opts["torch_threads"]))
        # the command resolves zoo names and hub repositories too; the zoo sits above the algorithms,
        # so it is imported here, at the command's edge, not by upsample_dataset
        from dmzoo.zoo import load_model

        module, _ = load_model(str(opts["model"]))
        if not hasattr(module, "synthesize"):
            raise ValueError(f"model {opts['model']} is a {getattr(module, 'algorithm_name', '?')!r} checkpoint, "
                             "not a data synthesizer (it has no synthesize())")
        out = upsample_dataset(module, str(opts["dataset"]), str(opts["out"]), opts["size"], mix=str(opts["mix"]),
                               solver=opts["solver"], steps=opts["steps"], temperature=opts["temperature"],
                               clip_to_data=opts["clip_to_data"], seed=opts["seed"], batch_size=opts["batch_size"],
                               drop_keys=list(opts["drop_keys"] or []), overwrite=bool(opts["overwrite"]),
                               data_root=opts["data_root"], progress=bool(opts["progress"]),
                               command="dmzoo synthesize " + " ".join(args))
    except (ValueError, FileNotFoundError, FileExistsError, KeyError) as err:
        message = err.args[0] if isinstance(err, KeyError) and err.args else err
        print(f"error: {' '.join(str(message).split())}", file=sys.stderr)
        return 2
    store = EpisodeStore.open(out)
    print(f"wrote {out}: {store.num_steps} transitions in {store.num_episodes} episodes "
          f"({store.card.get('synthetic_steps')} synthetic)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
