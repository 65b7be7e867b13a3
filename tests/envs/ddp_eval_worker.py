"""Runs one evaluation over 2 gloo (CPU) processes and writes each rank's result as JSON.

The processes are forked after the imports, so they do not pay for importing torch again.

Usage: python ddp_eval_worker.py OUT.json EPISODES NUM_ENVS SEED
"""

from __future__ import annotations

import dataclasses
import json
import os
import socket
import sys

import torch.distributed as dist
import torch.multiprocessing as mp
from toy_tasks import TOY_TASK, ScriptedAgent, register_toy

from dmzoo.envs import metrics  # noqa: F401  (torchmetrics, imported once before forking)
from dmzoo.envs.evaluate import evaluate


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _run(rank: int, world: int, port: int, out: str, episodes: int, num_envs: int, seed: int) -> None:
    os.environ["MASTER_ADDR"], os.environ["MASTER_PORT"] = "127.0.0.1", str(port)
    dist.init_process_group("gloo", rank=rank, world_size=world)
    try:
        register_toy()
        result = evaluate(ScriptedAgent(), TOY_TASK, episodes=episodes, num_envs=num_envs, seed=seed)
        # more ranks than episodes: rank 1 runs none and still takes part in the reduction
        lone = evaluate(ScriptedAgent(), TOY_TASK, episodes=1, num_envs=num_envs, seed=seed)
        local = evaluate(ScriptedAgent(), TOY_TASK, episodes=episodes, num_envs=num_envs, seed=seed, distributed=False)
        payload = {
            "rank": rank,
            "summary": result.summary,
            "records": [dataclasses.asdict(r) for r in result.records],
            "world_size": result.config["world_size"],
            "local_summary": local.summary,
            "local_world_size": local.config["world_size"],
            "lone_episodes": [r.episode for r in lone.records],
            "lone_score": lone.summary["score"],
        }
        with open(f"{out}.rank{rank}", "w") as f:
            json.dump(payload, f)
    finally:
        dist.destroy_process_group()


if __name__ == "__main__":
    out, episodes, num_envs, seed = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
    mp.start_processes(
        _run, args=(2, _free_port(), out, episodes, num_envs, seed), nprocs=2, join=True, start_method="fork"
    )
