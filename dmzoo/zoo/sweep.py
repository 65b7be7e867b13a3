"""Re-sample one checkpoint with every (solver, step count) pair: the sampling-steps figure.

:func:`run_sweep` evaluates a zoo entry (a zoo name, hub repository, entry, run or export folder) on its task with
each solver at each step count, from the same evaluation seeds, so the rows differ only by how the
model is sampled. :func:`write_sweep` writes the table (CSV and markdown), the rows as JSON and a
PNG of score against steps, one line per solver, with the 95 % interval as a band.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from .api import load_model

COLUMNS = ("solver", "steps", "score", "score_ci_low", "score_ci_high", "success_rate", "episodes", "latency_ms")


def run_sweep(model: str | os.PathLike, solvers: Sequence[str], steps: Sequence[int], task: str | None = None,
              episodes: int = 10, num_envs: int = 1, seed: int = 0, max_episode_steps: int | None = None,
              progress: bool = False, module: Any = None,
              sampling: dict[str, Any] | None = None) -> list[dict[str, Any]]:
    """One row per (solver, steps): the evaluation summary of the entry sampled that way.

    ``sampling`` holds further options fixed for every row (e.g. ``{"candidates": 16}``).
    """
    from dmzoo.envs.agent import resolve_agent
    from dmzoo.envs.evaluate import evaluate

    if not solvers or not steps:
        raise ValueError(f"a sweep needs at least one solver and one step count, got solvers={list(solvers)} "
                         f"steps={list(steps)}")
    bad = [n for n in steps if int(n) < 1]
    if bad:
        raise ValueError(f"step counts must be >= 1, got {bad}")
    if module is None:  # a zoo name, hub repository, entry, run or export folder
        module, config = load_model(model)
        task = task or config.get("task")
    task = task or getattr(module, "zoo_entry", {}).get("task")
    if not task:
        raise ValueError(f"{model}: neither its model card nor its config names a task; pass task=NAME")
    rows = []
    for solver in solvers:
        for n in steps:
            agent = resolve_agent(module, {**dict(sampling or {}), "solver": str(solver), "steps": int(n)})
            result = evaluate(agent, task, episodes=episodes, num_envs=num_envs, seed=seed,
                              max_episode_steps=max_episode_steps, progress=progress)
            s = result.summary
            rows.append({"solver": str(solver), "steps": int(n), "score": float(s["score"]),
                         "score_ci_low": float(s["score_ci_low"]), "score_ci_high": float(s["score_ci_high"]),
                         "success_rate": float(s["success_rate"]), "episodes": int(s["episodes"]),
                         "latency_ms": float(s["latency_ms"])})
    return rows


def sweep_markdown(rows: Sequence[dict[str, Any]]) -> str:
    """A markdown table: one row per solver, one column per step count, cells ``score [lo, hi]``."""
    steps = sorted({r["steps"] for r in rows})
    solvers = list(dict.fromkeys(r["solver"] for r in rows))
    cell = {(r["solver"], r["steps"]): r for r in rows}
    fmt = lambda x: "nan" if math.isnan(x) else f"{x:.3f}"  # noqa: E731
    lines = ["| solver | " + " | ".join(f"{n} steps" for n in steps) + " |",
             "| --- |" + " --- |" * len(steps)]
    for solver in solvers:
        cells = []
        for n in steps:
            r = cell.get((solver, n))
            cells.append("" if r is None else
                         f"{fmt(r['score'])} [{fmt(r['score_ci_low'])}, {fmt(r['score_ci_high'])}]")
        lines.append(f"| {solver} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _atomic_write(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def plot_sweep(rows: Sequence[dict[str, Any]], path: str | os.PathLike, title: str = "") -> Path:
    """PNG of score vs steps (log axis), one line per solver, 95 % interval shaded."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4), dpi=120)
    for solver in dict.fromkeys(r["solver"] for r in rows):
        pts = sorted((r for r in rows if r["solver"] == solver), key=lambda r: r["steps"])
        x = [r["steps"] for r in pts]
        ax.plot(x, [r["score"] for r in pts], marker="o", label=solver)
        ax.fill_between(x, [r["score_ci_low"] for r in pts], [r["score_ci_high"] for r in pts], alpha=0.15)
    ax.set_xscale("log")
    ticks = sorted({r["steps"] for r in rows})
    ax.set_xticks(ticks, [str(t) for t in ticks])  # label the step counts swept, not powers of ten
    ax.minorticks_off()
    ax.set_xlabel("sampling steps")
    ax.set_ylabel("score")
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.legend()
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    path = Path(path)
    _atomic_write(path, buf.getvalue())
    return path


def write_sweep(rows: Sequence[dict[str, Any]], out_dir: str | os.PathLike, title: str = "") -> dict[str, Path]:
    """Write ``sweep.csv``, ``sweep.md``, ``sweep.json`` and ``sweep.png`` into ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    text = io.StringIO()
    writer = csv.DictWriter(text, fieldnames=COLUMNS)
    writer.writeheader()
    writer.writerows({k: r[k] for k in COLUMNS} for r in rows)
    paths = {"csv": out / "sweep.csv", "md": out / "sweep.md", "json": out / "sweep.json", "png": out / "sweep.png"}
    _atomic_write(paths["csv"], text.getvalue().encode())
    _atomic_write(paths["md"], ((f"# {title}\n\n" if title else "") + sweep_markdown(rows)).encode())
    _atomic_write(paths["json"], json.dumps(list(rows), indent=2).encode())
    plot_sweep(rows, paths["png"], title)
    return paths
