"""Run by test_training.py: train with DDP and save each rank's EMA and trained weights."""

from __future__ import annotations

import sys
from pathlib import Path

import torch

from dmzoo.train import build_module, compose_config, _plain, build_datamodule, train


def run(out: Path, overrides: list[str]) -> None:
    cfg = compose_config(overrides)
    plain = _plain(cfg)
    torch.manual_seed(int(plain["seed"]))
    init = build_module(plain, build_datamodule(plain)).state_dict()
    result = train(cfg)
    rank = torch.distributed.get_rank() if torch.distributed.is_initialized() else 0
    out.mkdir(parents=True, exist_ok=True)
    torch.save({"state": result.module.state_dict(), "init": init,
                "world_size": torch.distributed.get_world_size() if torch.distributed.is_initialized() else 1},
               out / f"rank{rank}.pt")


if __name__ == "__main__":
    run(Path(sys.argv[1]), sys.argv[2:])
