"""Evaluate trained PushT policies with DDPM and DDIM at several step counts, next to the expert's score.

    python scripts/train/pusht_results.py RUN_DIR [RUN_DIR ...] --episodes 50 --num-envs 10 \
        --output results.json

Every model is evaluated on the same seeded episodes (``dmzoo.envs.evaluate``) for each solver and
step count, from the one exported checkpoint (its EMA weights). The expert row is computed from the
dataset the policies were trained on: the task's score (max over the episode of
``clip(coverage / 0.95, 0, 1)``) of each recorded expert episode.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch

from dmzoo.algos.loading import load_model
from dmzoo.data import resolve_dataset
from dmzoo.data.store import EpisodeStore
from dmzoo.envs import evaluate
from dmzoo.envs.cli import format_table


def expert_score(dataset: str) -> dict[str, float]:
    """Mean and standard error of the PushT score of the expert episodes stored in ``dataset``."""
    store = EpisodeStore.open(resolve_dataset(dataset))
    coverage = np.asarray(store.array("info/coverage")[:], dtype=np.float64).reshape(-1)
    ends = np.asarray(store.episode_ends)
    starts = np.concatenate([[0], ends[:-1]])
    best = np.array([coverage[s:e].max() for s, e in zip(starts, ends)])
    scores = np.clip(best / 0.95, 0.0, 1.0)
    return {"score": float(scores.mean()), "score_stderr": float(scores.std(ddof=1) / math.sqrt(len(scores))),
            "episodes": int(len(scores)), "success_rate": float((best > 0.95).mean())}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", nargs="+", help="run folders (or export folders) of trained PushT policies")
    p.add_argument("--solvers", default="ddpm,ddim")
    p.add_argument("--steps", default="5,10,50")
    p.add_argument("--episodes", type=int, default=50)
    p.add_argument("--num-envs", type=int, default=10)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1, help="torch threads (small networks on a shared CPU)")
    p.add_argument("--output", help="write all results as JSON here")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    rows, results = [], []
    for run in args.runs:
        module, config = load_model(run)
        for solver in args.solvers.split(","):
            for steps in map(int, args.steps.split(",")):
                start = time.perf_counter()
                agent = module.make_agent(seed=args.seed, solver=solver, steps=steps)
                result = evaluate(agent, config["task"], episodes=args.episodes, num_envs=args.num_envs,
                                  seed=args.seed)
                s = result.summary
                entry = {"run": str(run), "algorithm": config["algorithm"], "network": config["params"]["network"],
                         "train_steps": config.get("train", {}).get("steps"), "sampling": agent.sampling,
                         "wall_s": time.perf_counter() - start, **{k: float(v) for k, v in s.items()}}
                results.append(entry)
                rows.append([config["algorithm"], config["params"]["network"], solver, str(steps),
                             f"{s['score']:.3f} +- {s['score_stderr']:.3f}", f"{s['success_rate']:.2f}",
                             f"{s['latency_ms']:.1f}", str(int(s["episodes"]))])
                print(rows[-1], flush=True)
    dataset = load_model(args.runs[0])[1].get("dataset", "pusht-state")
    exp = expert_score(dataset)
    rows.append(["expert", "scripted planner", "-", "-", f"{exp['score']:.3f} +- {exp['score_stderr']:.3f}",
                 f"{exp['success_rate']:.2f}", "-", str(exp["episodes"])])
    print(format_table(rows, ["algorithm", "network", "solver", "steps", "score (mean +- s.e.)", "success",
                              "ms/act", "episodes"]))
    if args.output:
        tmp = Path(args.output).with_name(f".{Path(args.output).name}.tmp")
        tmp.write_text(json.dumps({"models": results, "expert": {"dataset": dataset, **exp}}, indent=2))
        os.replace(tmp, args.output)
    return 0


if __name__ == "__main__":
    sys.exit(main())
