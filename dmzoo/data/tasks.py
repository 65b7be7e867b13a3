"""Dataset names -> store paths, so DataModules can be built by name as well as by path.

Stores live in a dataset root: ``$DMZOO_DATA_DIR`` if set, else ``~/.cache/dmzoo/datasets``. A
name resolves to ``<root>/<name>.zarr`` (also with ``-`` read as ``_``); task names (``hopper``,
``pointmaze-umaze``) and the D4RL-style dataset names of the task registry (``hopper-medium``,
``maze2d-umaze``, ``pusht``) are aliases of the generated datasets' names.
"""

from __future__ import annotations

import os
from pathlib import Path

DATA_DIR_ENV = "DMZOO_DATA_DIR"

# Task names and D4RL-style dataset names -> names of the stores the generators write. (A
# mapping owned here rather than a lookup in dmzoo.envs: the data layer never imports upward.)
DATASET_ALIASES: dict[str, str] = {
    "pusht": "pusht_keypoints",
    "pusht-keypoints": "pusht_keypoints",
    "pusht-state": "pusht_state",
    "pusht-image": "pusht_image",
    "lift": "lift_scripted",
    **{f"maze2d-{m}": f"pointmaze_{m}" for m in ("umaze", "medium", "large")},
    **{f"pointmaze-{m}": f"pointmaze_{m}" for m in ("umaze", "medium", "large")},
    **{env: f"{env}_medium" for env in ("hopper", "halfcheetah", "walker2d")},
    **{f"{env}-{kind}": f"{env}_{kind.replace('-', '_')}"
       for env in ("hopper", "halfcheetah", "walker2d") for kind in ("medium", "expert", "medium-replay")},
}


def dataset_root() -> Path:
    """The folder named datasets are read from and written to."""
    env = os.environ.get(DATA_DIR_ENV)
    return Path(env).expanduser() if env else Path.home() / ".cache" / "dmzoo" / "datasets"


def resolve_dataset(name_or_path: str | os.PathLike, root: str | os.PathLike | None = None) -> Path:
    """Path of a store given as a path or a dataset name; ``FileNotFoundError`` if neither exists."""
    candidate = Path(name_or_path).expanduser()
    if candidate.exists():
        return candidate
    name = str(name_or_path)
    if os.sep in name or name.endswith((".zarr", ".zip", ".hdf5")):
        raise FileNotFoundError(f"dataset store {candidate} does not exist")
    base = Path(root).expanduser() if root is not None else dataset_root()
    tried = []
    for stem in dict.fromkeys([DATASET_ALIASES.get(name, name), name, name.replace("-", "_")]):
        for path in (base / f"{stem}.zarr", base / stem, base / f"{stem}.zarr.zip"):
            tried.append(str(path))
            if path.exists():
                return path
    raise FileNotFoundError(f"dataset {name!r} is neither an existing path nor a store in {base} (looked for "
                            f"{', '.join(tried)}); create it with `dmzoo data make` or `dmzoo data import`, or set "
                            f"{DATA_DIR_ENV}")
