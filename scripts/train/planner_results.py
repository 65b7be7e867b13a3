"""Evaluate exported diffusion planners on a task and time their planning, with and without warm start.

Every variant is one :func:`dmzoo.envs.evaluate` run of the export's planning agent with some
sampling options; the agent is wrapped to time each planning call both in wall-clock time and in
the calling thread's CPU time (the second is what other processes on a shared machine do not
inflate). Prints one JSON line per variant and writes them all to ``--out``.

    python scripts/train/planner_results.py --export runs/diffuser/export --task pointmaze-umaze \\
        --episodes 30 --variant plan: --variant warm:warm_start=true --out results.json
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
import yaml


class TimedAgent:
    """Forwards to a planning agent and records the wall and thread-CPU seconds of every ``act``."""

    def __init__(self, agent: Any) -> None:
        self.agent = agent
        self.n_obs_steps = agent.n_obs_steps
        self.n_action_steps = agent.n_action_steps
        self.wall: list[float] = []
        self.cpu: list[float] = []
        self.nfe: list[int] = []

    def reset(self, mask: Any = None) -> None:
        self.agent.reset(mask)

    def act(self, obs: Any) -> np.ndarray:
        w0, c0 = time.perf_counter(), time.thread_time()
        action = self.agent.act(obs)
        self.cpu.append(time.thread_time() - c0)
        self.wall.append(time.perf_counter() - w0)
        self.nfe.append(int(self.agent.last_plan.nfe))
        return action


class MazeControllerAgent:
    """The waypoint controller that generated the PointMaze datasets, on flattened observations
    ``[x, y, vx, vy, goal_x, goal_y]``: the data's own behaviour under the same evaluation."""

    def __init__(self, task: str) -> None:
        from dmzoo.data.generate.pointmaze import MazeWaypointController
        from dmzoo.envs import get_task

        env = get_task(task).make_env(max_episode_steps=1)
        self.controller = MazeWaypointController(env.unwrapped.maze)
        env.close()

    def act(self, obs: Any) -> np.ndarray:
        obs = np.asarray(obs, dtype=np.float64)
        return np.stack([self.controller.act(o[:4], o[4:6]) for o in obs]).astype(np.float32)


def run_controller(task: str, episodes: int, num_envs: int, seed: int) -> dict[str, Any]:
    from dmzoo.envs import evaluate

    result = evaluate(MazeControllerAgent(task), task, episodes=episodes, num_envs=num_envs, seed=seed)
    success = np.array([r.success for r in result.records], dtype=np.float64)
    n = len(result.records)
    return {"variant": "dataset_controller", "episodes": n, "seed": seed, "success_rate": float(success.mean()),
            "success_stderr": float(success.std(ddof=1) / np.sqrt(n)), "score": result.summary["score"],
            "score_stderr": result.summary["score_stderr"], "return_mean": result.summary["return_mean"]}


def parse_variant(text: str) -> tuple[str, dict[str, Any]]:
    """``"name:key=value,key=value"`` -> (name, options); values are parsed as YAML scalars."""
    name, _, rest = text.partition(":")
    if not name:
        raise ValueError(f"variant {text!r} must look like 'name:key=value,...'")
    opts: dict[str, Any] = {}
    for item in filter(None, rest.split(",")):
        key, eq, value = item.partition("=")
        if not eq:
            raise ValueError(f"variant option {item!r} must be key=value")
        opts[key.strip()] = yaml.safe_load(value)
    return name, opts


def run_variant(module: Any, task: str, name: str, opts: dict[str, Any], episodes: int, num_envs: int,
                seed: int) -> dict[str, Any]:
    from dmzoo.envs import evaluate

    agent = TimedAgent(module.make_agent(seed=seed, **opts))
    t0 = time.perf_counter()
    result = evaluate(agent, task, episodes=episodes, num_envs=num_envs, seed=seed)
    s = result.summary
    n = len(result.records)
    success = np.array([r.success for r in result.records], dtype=np.float64)
    return {
        "variant": name, "options": opts, "episodes": n, "num_envs": num_envs, "seed": seed,
        "success_rate": float(success.mean()), "success_stderr": float(success.std(ddof=1) / np.sqrt(n)),
        "score": s["score"], "score_stderr": s["score_stderr"], "return_mean": s["return_mean"],
        "plan_calls": len(agent.wall), "env_steps_per_plan": module.action_steps,
        "nfe_per_plan": float(np.mean(agent.nfe)),
        "ms_per_plan_wall": 1000 * float(np.mean(agent.wall)),
        "ms_per_plan_cpu": 1000 * float(np.mean(agent.cpu)),
        "ms_per_env_decision_cpu": 1000 * float(np.mean(agent.cpu)) / num_envs,
        "eval_wall_s": time.perf_counter() - t0,
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--export", default=None, help="export folder (config.yaml + model.safetensors)")
    parser.add_argument("--controller", action="store_true",
                        help="also evaluate the PointMaze datasets' waypoint controller (reference)")
    parser.add_argument("--task", required=True)
    parser.add_argument("--episodes", type=int, default=30)
    parser.add_argument("--num-envs", type=int, default=10)
    parser.add_argument("--seed", type=int, default=10000)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--variant", action="append", default=None,
                        help="name:key=value,... sampling options (repeatable; default: the export's defaults)")
    parser.add_argument("--out", type=Path, default=None, help="JSON file for all variants")
    args = parser.parse_args(argv)

    from dmzoo.algos import load_export

    torch.set_num_threads(args.threads)
    rows = []
    if args.controller:
        row = run_controller(args.task, args.episodes, args.num_envs, args.seed)
        print(json.dumps(row), flush=True)
        rows.append(row)
    if args.export is None and not args.controller:
        parser.error("pass --export and / or --controller")
    module = load_export(args.export) if args.export is not None else None
    for text in (args.variant or ["default:"]) if module is not None else []:
        name, opts = parse_variant(text)
        row = run_variant(module, args.task, name, opts, args.episodes, args.num_envs, args.seed)
        row["export"] = str(args.export)
        print(json.dumps(row), flush=True)
        rows.append(row)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=args.out.parent, prefix=f".{args.out.name}.")
        with os.fdopen(fd, "w") as f:
            json.dump(rows, f, indent=1)
        os.replace(tmp, args.out)


if __name__ == "__main__":
    main()
