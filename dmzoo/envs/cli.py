"""``dmzoo tasks`` and ``dmzoo eval``: list the registered tasks; evaluate an agent and print a summary.

The project-level ``dmzoo`` dispatcher calls :func:`tasks_main` and :func:`eval_main` with the
remaining arguments. ``eval_main`` evaluates the built-in random agent by itself; checkpoints are
turned into agents by the ``load_agent(source, sampling)`` function the dispatcher passes in (the
model zoo's loader), so this module does not depend on how checkpoints are stored.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any


from dmzoo.envs.agent import Agent, RandomAgent
from dmzoo.envs.evaluate import EvalResult, evaluate
from dmzoo.envs.registry import Task, get_task, list_tasks

LoadAgent = Callable[[str, dict[str, Any]], Agent]


def _shape_text(task: Task) -> str:
    obs = task.shape_meta["obs"]
    if task.array_obs:
        return "x".join(map(str, obs["obs"]["shape"]))
    return ", ".join(f"{k}:{'x'.join(map(str, v['shape']))}" for k, v in obs.items())


def format_table(rows: Sequence[Sequence[str]], header: Sequence[str]) -> str:
    """A plain-text table with left-aligned columns."""
    widths = [max(len(str(x)) for x in col) for col in zip(header, *rows)]
    line = lambda cells: "  ".join(str(c).ljust(w) for c, w in zip(cells, widths)).rstrip()  # noqa: E731
    return "\n".join([line(header), line(["-" * w for w in widths]), *map(line, rows)])


def tasks_table(tasks: Sequence[Task]) -> str:
    """The ``dmzoo tasks`` table: name, observation and action shapes, steps, dataset, score, availability."""
    rows = []
    for t in tasks:
        ok, _ = t.available()
        rows.append([
            t.name, _shape_text(t), "x".join(map(str, t.action_shape)), str(t.max_episode_steps),
            t.dataset, t.score_name, "yes" if ok else "no",
        ])
    return format_table(rows, ["task", "observation", "action", "steps", "dataset", "score", "installed"])


def tasks_main(argv: list[str]) -> int:
    """``dmzoo tasks [--tag TAG] [--json]``: list the registered tasks."""
    parser = argparse.ArgumentParser(prog="dmzoo tasks", description="List the registered evaluation tasks.")
    parser.add_argument("--tag", help="only tasks with this tag (e.g. pusht, d4rl, robosuite, image)")
    parser.add_argument("--json", action="store_true", help="print JSON instead of a table")
    args = parser.parse_args(argv)
    tasks = [t for t in list_tasks() if args.tag is None or args.tag in t.tags]
    if args.tag is not None and not tasks:
        print(f"error: no task has tag {args.tag!r}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps([
            {"name": t.name, "shape_meta": t.shape_meta, "max_episode_steps": t.max_episode_steps, "dataset": t.dataset,
             "score": t.score_name, "tags": list(t.tags), "installed": t.available()[0], "description": t.description}
            for t in tasks
        ], indent=2))
    else:
        print(tasks_table(tasks))
    return 0


def _fmt(x: float, digits: int = 3) -> str:
    return "nan" if math.isnan(x) else f"{x:.{digits}f}"


def summary_table(result: EvalResult) -> str:
    """The ``dmzoo eval`` summary: score with its 95 % interval, success, length, latency."""
    s = result.summary
    rows = [
        ["task", result.task],
        ["episodes", str(int(s["episodes"]))],
        ["score", f"{_fmt(s['score'])} +- {_fmt(s['score_stderr'])} (s.e.)"],
        ["95% CI", f"[{_fmt(s['score_ci_low'])}, {_fmt(s['score_ci_high'])}]"],
        ["success rate", _fmt(s["success_rate"])],
        ["return (mean)", _fmt(s["return_mean"])],
        ["episode length", _fmt(s["length_mean"], 1)],
        ["terminated / truncated", f"{_fmt(s['terminated_rate'], 2)} / {_fmt(s['truncated_rate'], 2)}"],
        ["decision latency", f"{_fmt(s['latency_ms'], 2)} ms per act"],
    ]
    return format_table(rows, ["metric", "value"])


def write_json(path: str | os.PathLike[str], payload: Any) -> None:
    """Write ``payload`` as JSON through a temporary file and a rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(payload, indent=2, default=float))
    os.replace(tmp, path)


def build_eval_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="dmzoo eval", description="Evaluate an agent on a registered task by rollouts.")
    p.add_argument("task", help="registered task name (see `dmzoo tasks`)")
    p.add_argument("--agent", default="random", help="'random', or a checkpoint / zoo entry the loader understands")
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--num-envs", type=int, default=1)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--vectorization", choices=("sync", "async"), default="sync")
    p.add_argument("--solver", help="sampling solver of the model (e.g. ddim, dpmsolver++)")
    p.add_argument("--steps", type=int, help="number of sampling steps")
    p.add_argument("--n-obs-steps", type=int)
    p.add_argument("--n-action-steps", type=int)
    p.add_argument("--max-episode-steps", type=int)
    p.add_argument("--video-dir", help="save the first episode as a GIF here")
    p.add_argument("--output", help="write the summary and per-episode records as JSON here")
    p.add_argument("--no-progress", action="store_true")
    return p


def eval_main(argv: list[str], load_agent: LoadAgent | None = None) -> int:
    """``dmzoo eval TASK [--agent ...]``: run the evaluation, print the summary table, exit 0 / 2 on bad input."""
    args = build_eval_parser().parse_args(argv)
    try:
        task = get_task(args.task)
        ok, why = task.available()
        if not ok:
            raise ValueError(why)
        sampling = {k: v for k, v in (("solver", args.solver), ("steps", args.steps)) if v is not None}
        if args.agent == "random":
            if sampling:
                raise ValueError("--solver/--steps apply to a model; the random agent has none")
            agent: Agent = RandomAgent(task.spaces()[1], seed=args.seed, n_action_steps=args.n_action_steps)
        elif load_agent is None:
            raise ValueError(f"cannot load agent {args.agent!r}: no checkpoint loader is available here")
        else:
            agent = load_agent(args.agent, sampling)
        result = evaluate(
            agent, task, episodes=args.episodes, num_envs=args.num_envs, seed=args.seed,
            vectorization=args.vectorization, n_obs_steps=args.n_obs_steps, n_action_steps=args.n_action_steps,
            max_episode_steps=args.max_episode_steps, video_dir=args.video_dir, progress=not args.no_progress,
        )
    except (ValueError, FileNotFoundError, ModuleNotFoundError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(summary_table(result))
    if args.output:
        write_json(args.output, {
            "task": result.task, "agent": args.agent, "sampling": sampling, "config": result.config,
            "summary": result.summary, "records": [dataclasses.asdict(r) for r in result.records],
        })
    return 0


def main(argv: list[str] | None = None) -> int:
    """Stand-alone entry (``python -m dmzoo.envs.cli tasks|eval ...``) until the project CLI dispatches here."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] not in ("tasks", "eval"):
        print("usage: python -m dmzoo.envs.cli {tasks,eval} ...", file=sys.stderr)
        return 2
    return tasks_main(argv[1:]) if argv[0] == "tasks" else eval_main(argv[1:])


if __name__ == "__main__":
    sys.exit(main())
