"""``dmzoo data import|info|make``: convert datasets, describe stores, generate datasets.

    dmzoo data import SOURCE OUT [--format d4rl|minari|robomimic|diffusion_policy] [--overwrite]
                      [--env-id ID] [--obs-keys a,b] [--low-dim-keys a,b] [--filter-key train]
                      [--keys a,b] [--rename old=new,...]
    dmzoo data info PATH [--json] [--verify]
    dmzoo data make NAME --out DIR [...]      (the simulator-based generators)

Errors print one line and exit non-zero.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from typing import Any

import numpy as np

from dmzoo.data.card import key_statistics
from dmzoo.data.converters import FORMATS, convert
from dmzoo.data.store import EpisodeStore
from dmzoo.data.tasks import resolve_dataset

# Per-format options of `import`, so an option the format does not use is an error, not ignored.
_FORMAT_OPTIONS = {
    "d4rl": {"env_id"},
    "minari": {"env_id", "obs_keys"},
    "robomimic": {"env_id", "obs_keys", "low_dim_keys", "filter_key"},
    "diffusion_policy": {"env_id", "keys", "rename"},
}


def _csv(text: str) -> list[str]:
    items = [t.strip() for t in text.split(",") if t.strip()]
    if not items:
        raise argparse.ArgumentTypeError(f"expected a comma-separated list, got {text!r}")
    return items


def _pairs(text: str) -> dict[str, str]:
    out = {}
    for item in _csv(text):
        if item.count("=") != 1:
            raise argparse.ArgumentTypeError(f"expected old=new pairs, got {item!r}")
        old, new = item.split("=")
        out[old.strip()] = new.strip()
    return out


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="dmzoo data", description="Episode stores: import, inspect, generate.")
    sub = parser.add_subparsers(dest="command", required=True)
    imp = sub.add_parser("import", help="convert a D4RL/Minari/Robomimic HDF5 or diffusion_policy zarr file")
    imp.add_argument("source")
    imp.add_argument("out", help="path of the store to write (e.g. hopper_medium.zarr)")
    imp.add_argument("--format", choices=FORMATS, default=None, help="source format (default: detected)")
    imp.add_argument("--overwrite", action="store_true", help="replace an existing store")
    imp.add_argument("--env-id", default=None, help="environment id to record (default: read from the source)")
    imp.add_argument("--obs-keys", type=_csv, default=None, help="minari/robomimic: observation keys to import")
    imp.add_argument("--low-dim-keys", type=_csv, default=None, help="robomimic: keys concatenated into obs")
    imp.add_argument("--filter-key", default=None, help="robomimic: import only the demos of mask/<key>")
    imp.add_argument("--keys", type=_csv, default=None, help="diffusion_policy: keys to import (default: all)")
    imp.add_argument("--rename", type=_pairs, default=None, help="diffusion_policy: old=new key renames")
    info = sub.add_parser("info", help="episodes, steps, keys, shapes and statistics of a store")
    info.add_argument("path", help="store path or dataset name")
    info.add_argument("--json", action="store_true", help="print everything as JSON")
    info.add_argument("--verify", action="store_true", help="recompute and check the checksum")
    make = sub.add_parser("make", help="generate a dataset with a simulator", add_help=False)
    make.add_argument("rest", nargs=argparse.REMAINDER)
    return parser


def _import(args: argparse.Namespace, argv: list[str]) -> int:
    from dmzoo.data.converters import detect_format

    fmt = args.format or detect_format(args.source)
    given = {k: getattr(args, k) for k in ("env_id", "obs_keys", "low_dim_keys", "filter_key", "keys", "rename")
             if getattr(args, k) is not None}
    unused = sorted(set(given) - _FORMAT_OPTIONS[fmt])
    if unused:
        flags = ", ".join("--" + u.replace("_", "-") for u in unused)
        raise ValueError(f"option(s) {flags} do not apply to format {fmt!r}")
    command = "dmzoo data " + " ".join(shlex.quote(a) for a in argv)
    store = convert(args.source, args.out, format=fmt, overwrite=args.overwrite, command=command, **given)
    print(f"wrote {store.path}: {store.num_episodes} episodes, {store.num_steps} steps, keys {', '.join(store.keys)}")
    return 0


def describe(store: EpisodeStore) -> dict[str, Any]:
    """Everything ``info`` reports, as a JSON-friendly dict."""
    lengths = store.episode_lengths
    out: dict[str, Any] = {
        "path": str(store.path), "episodes": store.num_episodes, "steps": store.num_steps,
        "episode_length": {"mean": float(lengths.mean()), "min": int(lengths.min()), "max": int(lengths.max())}
        if lengths.size else {},
        "attrs": {k: v for k, v in store.attrs.items() if k not in ("card", "keys")},
        "keys": {}, "card": store.card,
    }
    for key, (shape, dtype) in store.shapes().items():
        entry: dict[str, Any] = {"shape": list(shape), "dtype": dtype}
        if int(np.prod(shape, dtype=np.int64)) <= 64 and store.num_steps:
            entry["stats"] = key_statistics(np.asarray(store.array(key)[:]))
        out["keys"][key] = entry
    return out


def _fmt(values: list[float]) -> str:
    arr = np.asarray(values, dtype=np.float64)
    return f"[{arr.min():.4g} .. {arr.max():.4g}]" if arr.size > 1 else f"{arr.item():.4g}"


def _info(args: argparse.Namespace) -> int:
    store = EpisodeStore.open(resolve_dataset(args.path), verify=args.verify)
    report = describe(store)
    store.close()
    if args.json:
        print(json.dumps(report, indent=2, sort_keys=True, default=str))
        return 0
    attrs = report["attrs"]
    print(f"store     {report['path']}")
    for key in ("source", "env_id", "command", "created"):
        if attrs.get(key):
            print(f"{key:<9} {attrs[key]}")
    el = report["episode_length"]
    print(f"episodes  {report['episodes']}  steps {report['steps']}  length mean {el.get('mean', 0):.1f} "
          f"min {el.get('min', 0)} max {el.get('max', 0)}")
    print(f"{'key':<24} {'shape':<16} {'dtype':<8} mean (range over dims)   std               min        max")
    for key, entry in report["keys"].items():
        stats = entry.get("stats") or {}
        line = f"{key:<24} {str(tuple(entry['shape'])):<16} {entry['dtype']:<8}"
        if stats:
            line += (f" {_fmt(stats['mean']):<24} {_fmt(stats['std']):<17} {min(stats['min']):<10.4g} "
                     f"{max(stats['max']):.4g}")
        print(line)
    card = {k: v for k, v in report["card"].items() if isinstance(v, (int, float, str)) and k != "source_format"}
    if card:
        print("card      " + ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}"
                                      for k, v in sorted(card.items())))
    if args.verify:
        print("checksum  ok")
    return 0


def _make(rest: list[str]) -> int:
    try:
        from dmzoo.data.generate.registry import main as make_main
    except ImportError as err:
        raise ValueError(f"dataset generation is unavailable: {err}") from err
    return int(make_main(rest))


def main(argv: list[str]) -> int:
    """Run ``dmzoo data`` with ``argv`` (the words after ``data``); returns the exit status."""
    parser = build_parser()
    if argv[:1] == ["make"]:
        try:
            return _make(argv[1:])
        except (ValueError, FileNotFoundError, FileExistsError) as err:
            print(f"error: {err}", file=sys.stderr)
            return 1
    args = parser.parse_args(argv)
    try:
        if args.command == "import":
            return _import(args, argv)
        return _info(args)
    except (ValueError, FileNotFoundError, FileExistsError, KeyError) as err:
        message = err.args[0] if isinstance(err, KeyError) and err.args else err
        print(f"error: {message}", file=sys.stderr)
        return 1
