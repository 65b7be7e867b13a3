"""Under 2-process CPU DDP (gloo), DQL's and IDQL's actor, critics, targets and EMA copies stay
identical on both ranks although each rank sees a different shard of the data."""

from __future__ import annotations

import multiprocessing as mp
import os
import socket
from pathlib import Path

import torch

OBS, ACT = 4, 2


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _worker(rank: int, port: int, out: str) -> None:
    os.environ.update({"MASTER_ADDR": "127.0.0.1", "MASTER_PORT": str(port), "WORLD_SIZE": "2", "RANK": str(rank),
                       "LOCAL_RANK": str(rank), "NODE_RANK": "0"})
    torch.set_num_threads(1)
    g = torch.Generator().manual_seed(0)
    n = 64
    obs = torch.randn(n, OBS, generator=g)
    rows = [{"obs": obs[i], "action": torch.tanh(obs[i, :ACT]), "reward": obs[i, :1], "next_obs": obs[i],
             "terminal": torch.zeros(1)} for i in range(n)]
    for name in ("dql", "idql"):  # one pair of processes for both: start-up dominates the cost
        _fit(name, rows, rank, out)


def _fit(name: str, rows: list, rank: int, out: str) -> None:
    import lightning as L

    from dmzoo.algos.dql import DQL
    from dmzoo.algos.idql import IDQL
    from dmzoo.algos.offline_rl import ddp_strategy

    torch.manual_seed(0)  # the same initial weights on both ranks (DDP also broadcasts rank 0's)
    if name == "dql":
        module = DQL(OBS, ACT, network_params={"hidden_dim": 16, "n_layers": 1}, critic={"hidden_dim": 16},
                     ema_start=2, ema_every=1, optimizer={"lr": 1e-3})
    else:
        module = IDQL(OBS, ACT, network_params={"hidden_dim": 16, "n_blocks": 1}, critic={"hidden_dim": 16},
                      ema_start=2, optimizer={"lr": 1e-3})
    if rank == 0:
        torch.save({k: v.detach().clone() for k, v in module.state_dict().items()}, Path(out) / f"{name}-init.pt")
    n_opt = len(module.optimizer_groups())
    trainer = L.Trainer(accelerator="cpu", devices=2, strategy=ddp_strategy(), max_steps=4 * n_opt, max_epochs=-1,
                        logger=False, enable_checkpointing=False, enable_progress_bar=False,
                        enable_model_summary=False)
    trainer.fit(module, torch.utils.data.DataLoader(rows, batch_size=8, shuffle=True))
    torch.save({k: v.detach().clone() for k, v in module.state_dict().items()}, Path(out) / f"{name}-rank{rank}.pt")


def test_ranks_stay_identical_under_ddp(tmp_path) -> None:
    ctx = mp.get_context("spawn")
    port = _free_port()
    procs = [ctx.Process(target=_worker, args=(r, port, str(tmp_path))) for r in range(2)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(timeout=240)
        assert p.exitcode == 0, f"rank process exited with {p.exitcode}"
    for name in ("dql", "idql"):
        a, b = torch.load(tmp_path / f"{name}-rank0.pt"), torch.load(tmp_path / f"{name}-rank1.pt")
        assert int(a["updates"]) == 4
        assert any(k.startswith("actor_ema.") for k in a) and any("_target." in k for k in a)
        init = torch.load(tmp_path / f"{name}-init.pt")
        for key in a:
            assert torch.equal(a[key], b[key]), f"{name}: {key}"
        # not trivially equal: training moved the actor, the target twin and the EMA copy
        for key in ("actor.denoiser.affine_in.weight" if name == "idql" else "actor.denoiser.net.0.weight",
                    "critic.q1_target.net.0.weight"):
            assert not torch.equal(a[key], init[key]), f"{name}: {key} did not change"
        assert not torch.equal(a[next(k for k in a if k.startswith("actor_ema.denoiser"))],
                               init[next(k for k in a if k.startswith("actor_ema.denoiser"))])
