"""Dataset names -> generator functions, for ``scripts/data/make_dataset.py`` and ``dmzoo data make``."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from dmzoo.data.store import EpisodeStore


@dataclass(frozen=True)
class DatasetSpec:
    """How to make one named dataset: the generator call and its default size."""

    name: str
    description: str
    default_episodes: int
    make: Callable[..., EpisodeStore]  # make(out, episodes, seed=, resume=, overwrite=, progress=)


def _pusht(obs_type: str, image: bool = False) -> Callable[..., EpisodeStore]:
    def make(out: Path, episodes: int, **kw: object) -> EpisodeStore:
        from dmzoo.data.generate.pusht import generate_pusht

        return generate_pusht(out, episodes, obs_type=obs_type, image=image, **kw)  # type: ignore[arg-type]

    return make


def _pointmaze(maze: str, noisy: bool) -> Callable[..., EpisodeStore]:
    def make(out: Path, episodes: int, **kw: object) -> EpisodeStore:
        from dmzoo.data.generate.pointmaze import generate_pointmaze

        return generate_pointmaze(out, episodes, maze=maze, noisy=noisy, **kw)  # type: ignore[arg-type]

    return make


def _locomotion(env: str, kind: str) -> Callable[..., EpisodeStore]:
    def make(out: Path, episodes: int, **kw: object) -> EpisodeStore:
        from dmzoo.data.generate.locomotion import generate_locomotion

        return generate_locomotion(out, env=env, kind=kind, max_episodes=episodes, **kw)  # type: ignore[arg-type]

    return make


def _lift(out: Path, episodes: int, **kw: object) -> EpisodeStore:
    from dmzoo.data.generate.robosuite_lift import generate_lift

    return generate_lift(out, episodes, **kw)  # type: ignore[arg-type]


DATASETS: dict[str, DatasetSpec] = {}


def _register(spec: DatasetSpec) -> None:
    DATASETS[spec.name] = spec


_register(DatasetSpec("pusht_state", "PushT expert demos, gym-pusht 5-dim state observations", 200,
                      _pusht("state")))
_register(DatasetSpec("pusht_keypoints", "PushT expert demos, 9 keypoints + agent position (20 dims)", 200,
                      _pusht("keypoints")))
_register(DatasetSpec("pusht_image", "PushT expert demos with 96x96 images and keypoint observations", 200,
                      _pusht("keypoints", image=True)))
_register(DatasetSpec("lift_scripted", "robosuite Lift scripted demos (Robomimic HDF5 + store)", 50, _lift))
for _maze in ("umaze", "medium", "large"):
    for _noisy in (False, True):
        _register(DatasetSpec(f"pointmaze_{_maze}" + ("_noisy" if _noisy else ""),
                              f"PointMaze {_maze} maze2d-style multi-goal episodes"
                              + (" with action noise" if _noisy else ""), 1000 if _maze == "umaze" else 2000,
                              _pointmaze(_maze, _noisy)))
for _env in ("hopper", "halfcheetah", "walker2d"):
    for _kind in ("medium", "expert", "medium_replay"):
        _register(DatasetSpec(f"{_env}_{_kind}", f"{_env} {_kind}-like: linear policy from augmented random search",
                              100_000, _locomotion(_env, _kind)))


def main(argv: list[str] | None = None) -> int:
    """``make_dataset.py NAME --out DIR [--episodes N] [--seed S] [--overwrite] [--no-resume]``."""
    parser = argparse.ArgumentParser(prog="make_dataset.py", description="Generate a dataset with a real simulator.")
    parser.add_argument("name", help="dataset name; one of: " + ", ".join(DATASETS))
    parser.add_argument("--out", required=True, type=Path, help="folder the store is written to (<out>/<name>.zarr)")
    parser.add_argument("--episodes", type=int, default=None,
                        help="episodes (locomotion: maximum episodes; use --steps for the step budget)")
    parser.add_argument("--steps", type=int, default=None, help="locomotion only: number of environment steps")
    parser.add_argument("--from-store", type=Path, default=None,
                        help="pusht datasets only: re-label the episodes of an existing generated "
                             "PushT store with this observation variant instead of running the expert again")
    parser.add_argument("--search-cpu-s", type=float, default=None,
                        help="locomotion only: CPU seconds for the policy search (default 400)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--overwrite", action="store_true", help="replace an existing store")
    parser.add_argument("--no-resume", action="store_true", help="discard a partial store instead of continuing it")
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)
    spec = DATASETS.get(args.name)
    if spec is None:
        print(f"error: unknown dataset {args.name!r}; expected one of {', '.join(DATASETS)}", file=sys.stderr)
        return 2
    kw: dict[str, object] = {"seed": args.seed, "resume": not args.no_resume, "overwrite": args.overwrite,
                             "progress": not args.no_progress}
    is_locomotion = args.name.split("_")[0] in ("hopper", "halfcheetah", "walker2d")
    if args.steps is not None:
        if not is_locomotion:
            print(f"error: --steps applies to the locomotion datasets only, not {args.name!r}", file=sys.stderr)
            return 2
        kw["steps"] = args.steps
    if args.search_cpu_s is not None:
        if not is_locomotion:
            print(f"error: --search-cpu-s applies to the locomotion datasets only, not {args.name!r}", file=sys.stderr)
            return 2
        kw["ars_cpu_budget_s"] = args.search_cpu_s
    if args.from_store is not None:
        if args.name not in ("pusht_state", "pusht_keypoints", "pusht_image"):
            print(f"error: --from-store applies to the pusht datasets, not {args.name!r}", file=sys.stderr)
            return 2
        from dmzoo.data.generate.pusht import relabel_pusht

        out = args.out / f"{args.name}.zarr"
        args.out.mkdir(parents=True, exist_ok=True)
        try:
            obs_type = "keypoints" if args.name == "pusht_image" else args.name.split("_")[1]
            store = relabel_pusht(args.from_store, out, obs_type=obs_type, image=args.name == "pusht_image",  # type: ignore[arg-type]
                                  overwrite=args.overwrite, progress=not args.no_progress)
        except (ValueError, FileExistsError, FileNotFoundError) as err:
            print(f"error: {err}", file=sys.stderr)
            return 1
        print(f"wrote {out}: episodes={store.num_episodes}, steps={store.num_steps}")
        return 0
    episodes = args.episodes if args.episodes is not None else (10_000 if is_locomotion else spec.default_episodes)
    args.out.mkdir(parents=True, exist_ok=True)
    out = args.out / f"{args.name}.zarr"
    try:
        store = spec.make(out, episodes, **kw)
    except (ValueError, FileExistsError, FileNotFoundError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 1
    card = store.card
    summary = {k: card[k] for k in ("episodes", "steps", "return_mean", "success_rate", "max_coverage_mean",
                                    "normalized_score_mean", "wall_time_s") if k in card}
    print(f"wrote {out}: " + ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}"
                                       for k, v in summary.items()))
    return 0
