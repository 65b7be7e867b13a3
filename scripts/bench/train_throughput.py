"""Training throughput of the offline-RL algorithms on CPU, and the share of step time outside the math.

For DQL and IDQL at batch 256 (the paper's networks), two measurements alternate in blocks so both
see the same machine load:

* **trainer**: gradient iterations per second of a real Lightning ``Trainer.fit`` over the
  transition DataModule (data loading, collation, the EMA / target updates, logging, loop
  bookkeeping included);
* **core**: the same iterations' forward, backward and optimizer steps alone, on a batch already
  in memory, without EMA / target updates.

``overhead = 1 - core_time / trainer_time`` is the fraction spent outside forward/backward. The last
line is ``train_overhead: <fraction>`` (the larger of the two algorithms; target: under 0.10).

    DMZOO_DATA_DIR=<datasets> python scripts/bench/train_throughput.py --dataset hopper_medium
    python scripts/bench/train_throughput.py --iterations 100 --blocks 2   # synthetic data when no dataset
"""

from __future__ import annotations

import argparse
import sys
import time
from typing import Any

import numpy as np
import torch


class _SyntheticTransitions(torch.utils.data.Dataset):
    """Hopper-sized random transitions, for machines without the generated datasets."""

    def __init__(self, n: int = 20_000, obs_dim: int = 11, action_dim: int = 3) -> None:
        g = torch.Generator().manual_seed(0)
        self.rows = {"obs": torch.randn(n, obs_dim, generator=g),
                     "action": torch.rand(n, action_dim, generator=g) * 2 - 1,
                     "reward": torch.randn(n, 1, generator=g), "next_obs": torch.randn(n, obs_dim, generator=g),
                     "terminal": torch.zeros(n, 1)}

    def __len__(self) -> int:
        return self.rows["obs"].shape[0]

    def __getitems__(self, idx: list[int]) -> dict[str, torch.Tensor]:
        i = torch.as_tensor(idx)
        return {k: v[i] for k, v in self.rows.items()}


def _loader(dataset: str | None, batch: int) -> tuple[Any, int, int]:
    if dataset:
        from dmzoo.data.datamodule import TransitionDataModule

        dm = TransitionDataModule(dataset, batch_size=batch)
        dm.setup("fit")
        dims = dm.dims()
        return dm.train_dataloader(), int(dims["obs"][0]), int(dims["action"][0])
    ds = _SyntheticTransitions()
    return torch.utils.data.DataLoader(ds, batch_size=batch, shuffle=True, drop_last=True,
                                       collate_fn=lambda b: b), 11, 3


def _build(name: str, obs_dim: int, action_dim: int) -> Any:
    from dmzoo.algos.dql import DQL
    from dmzoo.algos.idql import IDQL

    cls = {"dql": DQL, "idql": IDQL}[name]
    return cls(obs_dim, action_dim, optimizer={"schedule": "constant"})


def _trainer_time(module: Any, loader: Any, iterations: int) -> float:
    """Seconds per iteration between consecutive batch starts (start-up and tear-down excluded)."""
    import lightning as L

    stamps: list[float] = []

    class Stamp(L.Callback):
        def on_train_batch_start(self, *args: Any) -> None:
            stamps.append(time.perf_counter())

        def on_train_end(self, *args: Any) -> None:
            stamps.append(time.perf_counter())

    n_opt = len(module.optimizer_groups())
    trainer = L.Trainer(accelerator="cpu", devices=1, max_steps=(iterations + 1) * n_opt, max_epochs=-1,
                        logger=False, enable_checkpointing=False, enable_progress_bar=False,
                        enable_model_summary=False, num_sanity_val_steps=0, callbacks=[Stamp()])
    trainer.fit(module, loader)
    return (stamps[-1] - stamps[1]) / (len(stamps) - 2)  # from the 2nd batch start to the end


def _core_time(module: Any, batch: dict[str, torch.Tensor], iterations: int) -> float:
    module.train()
    gen = torch.Generator()
    keep = module.update_slow_copies
    module.update_slow_copies = lambda: None  # EMA / target updates count as overhead
    try:
        t0 = time.perf_counter()
        for i in range(iterations):
            gen.manual_seed(i)
            module.update(batch, gen)
        return (time.perf_counter() - t0) / iterations
    finally:
        module.update_slow_copies = keep


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--dataset", help="transition dataset name or path (default: synthetic Hopper-sized data)")
    p.add_argument("--batch-size", type=int, default=256)
    p.add_argument("--iterations", type=int, default=200, help="iterations per block")
    p.add_argument("--blocks", type=int, default=3, help="alternating trainer/core blocks")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--algos", default="dql,idql")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    import logging

    logging.getLogger("lightning.pytorch").setLevel(logging.ERROR)
    try:
        loader, obs_dim, action_dim = _loader(args.dataset, args.batch_size)
    except (ValueError, FileNotFoundError, KeyError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    batch = {k: torch.as_tensor(np.asarray(v)) for k, v in next(iter(loader)).items()}
    worst = 0.0
    for name in args.algos.split(","):
        torch.manual_seed(0)
        module = _build(name, obs_dim, action_dim)
        _core_time(module, batch, 5)  # warm-up (allocator, grid caches)
        trainer_s, core_s = [], []
        for _ in range(args.blocks):
            trainer_s.append(_trainer_time(module, loader, args.iterations))
            core_s.append(_core_time(module, batch, args.iterations))
        t, c = float(np.median(trainer_s)), float(np.median(core_s))
        overhead = max(0.0, 1.0 - c / t)
        worst = max(worst, overhead)
        print(f"{name}: {1.0 / t:.1f} it/s in the trainer, {1.0 / c:.1f} it/s forward/backward only "
              f"(batch {args.batch_size}, {args.threads} thread(s)); overhead {overhead:.3f}", flush=True)
    print(f"train_overhead: {worst:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
