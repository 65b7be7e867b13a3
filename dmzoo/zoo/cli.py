"""``dmzoo zoo list|pull|push|card``, ``dmzoo sweep`` and the model-loading ``dmzoo eval``, all ``key=value``.

* ``dmzoo zoo list [json=true]``: table of name, algorithm, task, score, size, revision.
* ``dmzoo zoo pull NAME``: fetch and verify an entry; a Hub entry is also added to the local zoo,
  so it loads offline afterwards under its ``org/name``.
* ``dmzoo zoo push run=RUN_DIR name=NAME [zoo=hf|PATH] [task=... solver=... steps=... tag=...]``.
* ``dmzoo zoo card NAME``: print the model card.
* ``dmzoo sweep model=NAME solvers=[ddpm,ddim] steps=[1,2,5,10,20] [episodes=... out=DIR]``.
* ``dmzoo eval model=NAME solver=ddim steps=10 episodes=50 [task=...]``.

Errors print one line and exit with status 2.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

from .overrides import REQUIRED, as_list, parse_overrides

ZOO_USAGE = "usage: dmzoo zoo {list,pull,push,card} [key=value ...]"


def _human_size(n: int) -> str:
    for unit in ("B", "KB", "MB", "GB"):
        if n < 1024 or unit == "GB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n} B"


def _list(argv: list[str]) -> int:
    from dmzoo.envs.cli import format_table

    from .api import list_entries

    opts = parse_overrides(argv, {"json": False}, "dmzoo zoo list")
    rows = list_entries()
    if opts["json"]:
        print(json.dumps(rows, indent=2, default=str))
        return 0
    table = [[r["name"], r.get("algorithm") or "-", r.get("task") or "-",
              "-" if r.get("score") is None else f"{r['score']:.3f}",
              _human_size(r["size"]) if "size" in r else "-",
              r.get("revision", "-") + (f" ({r['revisions']} revs)" if r.get("revisions", 1) > 1 else ""),
              r.get("source", "-") if "error" not in r else f"broken: {r['error']}"] for r in rows]
    print(format_table(table, ["name", "algorithm", "task", "score", "size", "revision", "source"]))
    return 0


def _pull(argv: list[str]) -> int:
    from .api import parse_source, resolve
    from .local import LocalZoo

    opts = parse_overrides(argv, {"name": REQUIRED}, "dmzoo zoo pull", positional="name")
    ref = resolve(str(opts["name"]))
    if parse_source(str(opts["name"])).kind == "hub":
        local = LocalZoo().push_folder(ref.path, ref.name)
        print(f"pulled hf://{ref.name}@{ref.revision} into the local zoo as {local.name}@{local.revision}")
        print(local.path)
    else:
        print(f"{ref.name}@{ref.revision} verified ({ref.source})")
        print(ref.path)
    return 0


def _push(argv: list[str]) -> int:
    from .api import publish

    schema: dict[str, Any] = {"run": REQUIRED, "name": REQUIRED, "zoo": None, "tag": None, "task": None,
                              "dataset": None, "solver": None, "steps": None, "eval": None, "command": None,
                              "description": ""}
    opts = parse_overrides(argv, schema, "dmzoo zoo push")
    zoo = opts["zoo"]
    name = str(opts["name"])
    if zoo == "hf":
        name, zoo = (name if name.startswith("hf://") else f"hf://{name}"), None
    evaluation = None
    if opts["eval"] is not None:  # the JSON written by `dmzoo eval output=...`
        summary = json.loads(Path(opts["eval"]).read_text()).get("summary")
        if not isinstance(summary, dict) or "score" not in summary:
            raise ValueError(f"{opts['eval']} has no evaluation summary with a score")
        evaluation = {k: summary[k] for k in ("score", "score_ci_low", "score_ci_high", "success_rate", "episodes")
                      if k in summary}
    ref = publish(opts["run"], name, zoo=zoo, tag=opts["tag"], task=opts["task"], dataset=opts["dataset"],
                  default_solver=opts["solver"], default_steps=opts["steps"], evaluation=evaluation,
                  training_command=opts["command"], description=opts["description"])
    where = f"hf://{ref.name}" if ref.source == "hub" else ref.name
    print(f"published {where}@{ref.revision}")
    return 0


def _card(argv: list[str]) -> int:
    from .api import parse_source, resolve
    from .entry import CARD_NAME
    from .hub import HubZoo

    opts = parse_overrides(argv, {"name": REQUIRED}, "dmzoo zoo card", positional="name")
    src = parse_source(str(opts["name"]))
    # a Hub card is shown without downloading the weights
    if src.kind == "hub":
        path = HubZoo().card_path(src.name, src.revision)
    else:
        path = resolve(str(opts["name"])).path / CARD_NAME
    print(Path(path).read_text(encoding="utf-8"))
    return 0


def _run(fn, argv: list[str]) -> int:
    try:
        return fn(argv)
    except (ValueError, FileNotFoundError, FileExistsError, ModuleNotFoundError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except Exception as err:  # network failures of the Hub backend (huggingface_hub / its HTTP client)
        if type(err).__module__.split(".")[0] not in ("huggingface_hub", "httpx", "httpx2") and not isinstance(
                err, OSError):
            raise
        print(f"error: {type(err).__name__}: {' '.join(str(err).split())}", file=sys.stderr)
        return 2


def zoo_main(argv: list[str]) -> int:
    """``dmzoo zoo SUBCOMMAND key=value ...``."""
    commands = {"list": _list, "pull": _pull, "push": _push, "card": _card}
    if not argv or argv[0] in ("-h", "--help"):
        print(ZOO_USAGE)
        return 0 if argv else 2
    if argv[0] not in commands:
        print(f"error: unknown zoo command {argv[0]!r}; expected one of {sorted(commands)}", file=sys.stderr)
        return 2
    return _run(commands[argv[0]], argv[1:])


def _sweep(argv: list[str]) -> int:
    from .sweep import run_sweep, sweep_markdown, write_sweep

    schema = {"model": REQUIRED, "solvers": REQUIRED, "steps": REQUIRED, "task": None, "episodes": 10,
              "num_envs": 1, "seed": 0, "max_episode_steps": None, "out": None, "progress": False}
    # any other key=value is a fixed sampling option of every row (candidates=16, temperature=0.5, ...)
    own = [a for a in argv if a.partition("=")[0] in schema]
    rest = [a for a in argv if a.partition("=")[0] not in schema]
    extra = parse_overrides(rest, {a.partition("=")[0]: None for a in rest}, "dmzoo sweep")
    opts = parse_overrides(own, schema, "dmzoo sweep")
    solvers, steps = as_list(opts["solvers"], "solvers", str), as_list(opts["steps"], "steps", int)
    rows = run_sweep(str(opts["model"]), solvers, steps, task=opts["task"], episodes=int(opts["episodes"]),
                     num_envs=int(opts["num_envs"]), seed=int(opts["seed"]),
                     max_episode_steps=opts["max_episode_steps"], progress=bool(opts["progress"]), sampling=extra)
    out = Path(opts["out"] or f"sweep-{str(opts['model']).replace('/', '_').replace(':', '_')}")
    paths = write_sweep(rows, out, title=f"{opts['model']}: score vs sampling steps")
    print(sweep_markdown(rows))
    print(f"wrote {paths['csv']}, {paths['md']}, {paths['json']} and {paths['png']}")
    return 0


def sweep_main(argv: list[str]) -> int:
    """``dmzoo sweep model=NAME solvers=[...] steps=[...] ...``."""
    return _run(_sweep, argv)


def eval_model_argv(argv: list[str]) -> list[str]:
    """Translate ``dmzoo eval model=NAME solver=... steps=... ...`` into :func:`dmzoo.envs.cli.eval_main` arguments.

    The task defaults to the one the model card names.
    """
    schema = {"model": REQUIRED, "task": None, "solver": None, "steps": None, "episodes": 10, "num_envs": 1,
              "seed": 0, "vectorization": "sync", "max_episode_steps": None, "video_dir": None, "output": None,
              "progress": True}
    opts = parse_overrides(argv, schema, "dmzoo eval")
    task = opts["task"]
    if task is None and str(opts["model"]) != "random":
        from .api import resolve
        from .card import read_card

        task = read_card(resolve(str(opts["model"])).path)["dmzoo"].get("task")
        if not task:
            raise ValueError(f"the model card of {opts['model']} names no task; pass task=NAME")
    if task is None:
        raise ValueError("dmzoo eval: the random agent needs task=NAME")
    out = [str(task), "--agent", str(opts["model"]), "--episodes", str(opts["episodes"]),
           "--num-envs", str(opts["num_envs"]), "--seed", str(opts["seed"]), "--vectorization", opts["vectorization"]]
    for key, flag in (("solver", "--solver"), ("steps", "--steps"), ("max_episode_steps", "--max-episode-steps"),
                      ("video_dir", "--video-dir"), ("output", "--output")):
        if opts[key] is not None:
            out += [flag, str(opts[key])]
    if not opts["progress"]:
        out.append("--no-progress")
    return out


def eval_main(argv: list[str]) -> int:
    """``dmzoo eval model=NAME ...``: evaluate a zoo entry, path or Hub model with any solver and steps."""
    from dmzoo.envs.cli import eval_main as envs_eval_main

    from .api import load_agent

    try:
        translated = eval_model_argv(argv)
    except (ValueError, FileNotFoundError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    return envs_eval_main(translated, load_agent=load_agent)


def main(argv: list[str] | None = None) -> int:
    """``python -m dmzoo.zoo.cli {zoo,sweep,eval} ...``: the same commands without the project dispatcher."""
    argv = list(sys.argv[1:] if argv is None else argv)
    commands = {"zoo": zoo_main, "sweep": sweep_main, "eval": eval_main}
    if not argv or argv[0] not in commands:
        print("usage: python -m dmzoo.zoo.cli {zoo,sweep,eval} [key=value ...]", file=sys.stderr)
        return 2
    return commands[argv[0]](argv[1:])


if __name__ == "__main__":
    sys.exit(main())
