"""One interface over the zoo backends: ``resolve`` / ``load`` / ``publish`` / ``list_entries``.

A source is one of:

* ``hf://org/name[@rev]``: a Hugging Face Hub repository (any Hub-compatible ``HF_ENDPOINT``);
* a path to an entry folder (``./runs/x/export``, ``/abs/entry``);
* ``name[@rev]``: the local zoo first (``$DMZOO_HOME``), then the entries shipped in ``zoo_cards/``.

Loading rebuilds the algorithm from ``config.yaml`` through the algorithm registry (no pickles, no
code from the entry), after the card's sha256 of every file and the allowed-file rule have been
checked, and loads ``model.safetensors`` strictly.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from dmzoo.algos.export import CONFIG_NAME, WEIGHTS_NAME, load_export, read_config

from .card import build_card, card_summary, read_card, write_card
from .entry import CARD_NAME, METRICS_NAME
from .hub import HubZoo, check_repo_id
from .local import EntryRef, LocalZoo, ShippedZoo, check_name, revision_id, verify_folder

HUB_PREFIX = "hf://"


@dataclass(frozen=True)
class Source:
    """A parsed source: ``kind`` is ``"hub"``, ``"path"`` or ``"name"``."""

    kind: str
    name: str
    revision: str | None = None


def _split_rev(text: str) -> tuple[str, str | None]:
    name, sep, rev = text.partition("@")
    if sep and not rev:
        raise ValueError(f"{text!r} ends with '@' but names no revision")
    return name, (rev if sep else None)


def parse_source(source: str | os.PathLike) -> Source:
    """Classify ``source`` (see the module docstring)."""
    text = os.fspath(source)
    if text.startswith(HUB_PREFIX):
        repo, rev = _split_rev(text[len(HUB_PREFIX):])
        return Source("hub", check_repo_id(repo), rev)
    # an existing folder, a Path, or anything spelt like a path is a path ("org/name" is a zoo name)
    if isinstance(source, os.PathLike) or os.path.isdir(text) or text.startswith((".", "/", "~")):
        path = Path(text).expanduser()
        if not path.is_dir():
            raise FileNotFoundError(f"entry folder {path} does not exist")
        return Source("path", str(path))
    name, rev = _split_rev(text)
    return Source("name", check_name(name), rev)


def resolve(source: str | os.PathLike, zoo: LocalZoo | None = None, shipped: ShippedZoo | None = None,
            hub: HubZoo | None = None) -> EntryRef:
    """The verified entry folder of ``source``, downloading it first for a Hub source."""
    src = parse_source(source)
    if src.kind == "hub":
        return (hub or HubZoo()).resolve(src.name, src.revision)
    if src.kind == "path":
        verify_folder(src.name)
        return EntryRef(src.name, revision_id(src.name), Path(src.name), "path")
    zoo = zoo or LocalZoo()
    shipped = shipped or ShippedZoo()
    if zoo.has(src.name):
        return zoo.resolve(src.name, src.revision)
    if shipped.has(src.name):
        return shipped.resolve(src.name, src.revision)
    known = sorted(set(zoo.names()) | set(shipped.names()))
    raise FileNotFoundError(f"no zoo entry {src.name!r} (local zoo {zoo.root}, shipped {shipped.root}); "
                            f"known entries: {known}; a Hub repository is written hf://org/name")


def load(source: str | os.PathLike, map_location: str = "cpu", zoo: LocalZoo | None = None,
         hub: HubZoo | None = None) -> Any:
    """Rebuild and return the module of ``source``, verified; ``module.zoo_entry`` holds its card fields.

    The module is in eval mode; its ``act()`` / ``synthesize()`` take any solver and step count of
    its family (the card's defaults are in ``module.zoo_entry["default_solver"|"default_steps"]``).
    """
    ref = resolve(source, zoo=zoo, hub=hub)
    meta = read_card(ref.path)
    module = load_export(ref.path, map_location=map_location)
    module.zoo_entry = {"name": ref.name, "revision": ref.revision, "source": ref.source, "path": str(ref.path),
                        **card_summary(meta)}
    # the card's default sampling (what its score was measured with) becomes the module's default,
    # so act() / make_agent() without options sample the way the card describes
    defaults = getattr(module, "sampling_defaults", None)
    if isinstance(defaults, dict):
        for key, card_key, kind in (("solver", "default_solver", str), ("steps", "default_steps", int)):
            if key in defaults and module.zoo_entry.get(card_key) is not None:
                defaults[key] = kind(module.zoo_entry[card_key])
    return module


def load_model(source: str | os.PathLike, map_location: str = "cpu") -> tuple[Any, dict[str, Any]]:
    """``(module, export config)`` of any model source ``dmzoo eval`` takes.

    A zoo name, ``hf://`` repository or entry folder (one with a model card) loads verified through
    :func:`load`; a training run or bare export folder (no card yet) loads as
    :func:`dmzoo.algos.loading.load_model` does. The config's ``task`` falls back to the card's.
    """
    path = Path(os.fspath(source)).expanduser()
    if path.is_dir() and not (path / CARD_NAME).is_file():
        from dmzoo.algos.loading import load_model as load_run

        return load_run(path, map_location=map_location)
    module = load(source, map_location=map_location)
    config = read_config(module.zoo_entry["path"])
    if not config.get("task") and module.zoo_entry.get("task"):
        config["task"] = module.zoo_entry["task"]
    return module, config


def load_agent(source: str, sampling: dict[str, Any]) -> Any:
    """The agent of a zoo entry for ``dmzoo eval``: sampling options default to the card's solver/steps."""
    from dmzoo.envs.agent import resolve_agent

    module = load(source)
    sampling = dict(sampling)
    entry = module.zoo_entry
    if "solver" not in sampling and entry.get("default_solver"):
        sampling["solver"] = entry["default_solver"]
    if "steps" not in sampling and entry.get("default_steps"):
        sampling["steps"] = int(entry["default_steps"])
    return resolve_agent(module, sampling)


def find_export(run_dir: str | os.PathLike) -> Path:
    """The exported model folder of a run: ``run_dir`` itself, or its newest ``**/config.yaml`` folder."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise FileNotFoundError(f"run folder {run_dir} does not exist")
    if (run_dir / CONFIG_NAME).is_file() and (run_dir / WEIGHTS_NAME).is_file():
        return run_dir
    found = [p.parent for p in run_dir.rglob(CONFIG_NAME) if (p.parent / WEIGHTS_NAME).is_file()]
    if not found:
        raise FileNotFoundError(f"{run_dir} holds no exported model ({CONFIG_NAME} + {WEIGHTS_NAME}); "
                                f"export one with dmzoo.algos.save_export")
    return max(found, key=lambda p: (p / WEIGHTS_NAME).stat().st_mtime)


def dataset_card(dataset: str | None) -> dict[str, Any] | None:
    """The data card of a generated store (policy, episodes, steps, success) when the store is found."""
    if not dataset:
        return None
    from dmzoo.data.tasks import resolve_dataset

    try:
        path = Path(resolve_dataset(dataset))
    except (ValueError, FileNotFoundError):
        return {"dataset": dataset}
    card_file = path / "card.json"
    if not card_file.is_file():
        return {"dataset": dataset, "store": path.name}
    card = json.loads(card_file.read_text())
    keep = ("env_id", "policy", "seed", "episodes", "steps", "success_rate", "final_coverage_mean", "return_mean",
            "obs_type")
    return {"dataset": dataset, "store": path.name, **{k: card[k] for k in keep if k in card}}


def _run_evaluation(metrics_file: Path) -> dict[str, Any] | None:
    """The final rollout evaluation ``dmzoo train`` logged into ``metrics.json`` (``eval/...`` keys)."""
    try:
        metrics = json.loads(metrics_file.read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(metrics, dict) or "eval/score" not in metrics:
        return None
    out = {k: float(metrics[f"eval/{k}"]) for k in ("score", "score_ci_low", "score_ci_high", "success_rate")
           if f"eval/{k}" in metrics}
    if "eval/episodes" in metrics:
        out["episodes"] = int(metrics["eval/episodes"])
    if "global_step" in metrics:
        out["step"] = int(metrics["global_step"])
    return out


def stage_entry(export_dir: str | os.PathLike, folder: str | os.PathLike, name: str, **card: Any) -> Path:
    """Copy an export into ``folder`` and write its model card (``card``: see :func:`build_card`)."""
    export_dir, folder = Path(export_dir), Path(folder)
    config = read_config(export_dir)  # refuses a format this dmzoo cannot load
    folder.mkdir(parents=True, exist_ok=True)
    for file in (CONFIG_NAME, WEIGHTS_NAME):
        shutil.copyfile(export_dir / file, folder / file)
    # training metrics: next to the export, or in the run folder that holds it (``dmzoo train``)
    for candidate in (export_dir / METRICS_NAME, export_dir.parent / METRICS_NAME):
        if candidate.is_file():
            shutil.copyfile(candidate, folder / METRICS_NAME)
            break
    for key in ("task", "dataset"):  # ``dmzoo train`` records them in the export's config
        if card.get(key) is None and isinstance(config.get(key), str):
            card[key] = config[key]
    eval_task = (config.get("eval") or {}).get("task") if isinstance(config.get("eval"), dict) else None
    if card.get("task") is None and isinstance(eval_task, str):  # the offline-RL training script records it there
        card["task"] = eval_task
    if card.get("evaluation") is None and (folder / METRICS_NAME).is_file():
        card["evaluation"] = _run_evaluation(folder / METRICS_NAME)
    if card.get("data_card") is None:
        card["data_card"] = dataset_card(card.get("dataset"))
    # without explicit defaults the card records the algorithm's own default sampling
    sampling = config["params"].get("sampling") if isinstance(config.get("params"), dict) else None
    if isinstance(sampling, dict):
        if card.get("default_solver") is None and sampling.get("solver") is not None:
            card["default_solver"] = str(sampling["solver"])
        if card.get("default_steps") is None and sampling.get("steps") is not None:
            card["default_steps"] = int(sampling["steps"])
    if card.get("default_steps") is not None:
        card["default_steps"] = int(card["default_steps"])
    write_card(folder, build_card(folder, name, config, **card))
    return folder


def publish(export_dir: str | os.PathLike, name: str, zoo: str | LocalZoo | HubZoo | None = None,
            tag: str | None = None, **card: Any) -> EntryRef:
    """Publish an exported model (or a run folder holding one) as a new revision of ``name``.

    ``zoo`` is a :class:`LocalZoo` (default: ``$DMZOO_HOME``), a :class:`HubZoo`, or a string: a
    local zoo folder or ``hf://`` (then ``name`` is the repository ``org/name``). ``card`` holds the
    model-card fields (``task``, ``dataset``, ``evaluation``, ``default_solver``, ``default_steps``,
    ``training_command``, ``data_card``, ``tags``, ``description``).
    """
    if isinstance(zoo, str):
        zoo = HubZoo() if zoo.startswith(HUB_PREFIX) else LocalZoo(zoo)
    zoo = zoo or LocalZoo()
    if name.startswith(HUB_PREFIX):
        name = name[len(HUB_PREFIX):]
        zoo = zoo if isinstance(zoo, HubZoo) else HubZoo()
    export = find_export(export_dir)
    with tempfile.TemporaryDirectory(prefix="dmzoo-push-") as tmp:
        staged = stage_entry(export, Path(tmp) / "entry", name, **card)
        if isinstance(zoo, HubZoo):
            return zoo.push_folder(staged, name)
        return zoo.push_folder(staged, name, tag=tag)


def list_entries(zoo: LocalZoo | None = None, shipped: ShippedZoo | None = None) -> list[dict[str, Any]]:
    """One row per entry of the local and shipped zoos: name, algorithm, task, score, size, revision."""
    zoo, shipped = zoo or LocalZoo(), shipped or ShippedZoo()
    rows = []
    for backend, names in ((zoo, zoo.names()), (shipped, [n for n in shipped.names() if not zoo.has(n)])):
        for name in names:
            try:
                ref = backend.resolve(name)
                meta = read_card(ref.path)
            except (ValueError, FileNotFoundError) as err:  # a broken entry is listed, not fatal
                rows.append({"name": name, "source": "broken", "error": str(err)})
                continue
            size = sum(p.stat().st_size for p in ref.path.iterdir() if p.is_file())
            revisions = len(zoo.revisions(name)) if backend is zoo else 1
            rows.append({"name": name, **card_summary(meta), "size": size, "revision": ref.revision,
                         "revisions": revisions, "source": ref.source})
    return rows
