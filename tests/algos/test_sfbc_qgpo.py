"""SfBC and QGPO: candidate selection, CEP's loss, energy guidance, option errors and 2-process CPU DDP.

Learning on a tiny batch, resume, act bounds and export are parametrised over every offline-RL
algorithm in test_offline_rl.py."""

from __future__ import annotations

import math
import multiprocessing as mp
import os
import socket
from pathlib import Path

import pytest
import torch
from test_offline_rl import ACT, OBS, TINY  # the shared tiny configurations of the offline-RL tests
from torch import nn

from dmzoo.algos.qgpo import QGPO, cep_loss, in_support_value
from dmzoo.algos.sfbc import SfBC, select_by_q

class _StubCritic(nn.Module):
    """A critic with known values: ``min Q(s, a) = 2 a_0`` (online and target)."""

    def q_min(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        return 2.0 * act[:, 0]

    target_min = q_min


def test_cep_training_moves_the_energy_towards_beta_q() -> None:
    torch.manual_seed(0)
    module = TINY["qgpo"]()
    module.critic = _StubCritic()
    g = torch.Generator().manual_seed(0)
    obs, fake = torch.randn(32, OBS, generator=g), torch.rand(32, 4, ACT, generator=g) * 2 - 1
    q = 2.0 * fake[..., 0]

    def clean_loss() -> float:  # CEP of the energy at (almost) clean actions
        with torch.no_grad():
            f = module.energy(fake.reshape(-1, ACT), torch.full((128,), 0.01), obs.repeat_interleave(4, 0))
            return cep_loss(f.reshape(32, 4), q, module.cep_beta).item()

    start = clean_loss()
    opt = torch.optim.Adam(module.energy.parameters(), lr=3e-3)
    for _ in range(300):
        loss = module.energy_loss(obs, fake, g)
        opt.zero_grad()
        loss.backward()
        opt.step()
    labels = torch.softmax(module.cep_beta * q, 1)
    entropy = -(labels * labels.log()).sum(1).mean().item()  # 0.57: CEP's minimum
    # an untrained energy is nearly flat (log 4 = 1.386); measured after 300 steps: 1.19
    assert start > 1.35 and clean_loss() < 1.3 and clean_loss() > entropy


def test_select_by_q_picks_the_highest_and_samples_the_softmax() -> None:
    cand = torch.arange(4.0).reshape(1, 4, 1).repeat(2, 1, 1)
    q = torch.tensor([[0.1, 2.0, -1.0, 1.9], [5.0, -2.0, 0.0, 4.0]])
    assert select_by_q(cand, q, "argmax", 1.0)[:, 0].tolist() == [1.0, 0.0]
    many = torch.tensor([[[0.0], [1.0]]]).repeat(4000, 1, 1)
    picks = select_by_q(many, torch.tensor([[0.0, 0.5]]).repeat(4000, 1), "softmax", 2.0,
                        torch.Generator().manual_seed(0))[:, 0]
    # P(pick 1) = e^1 / (1 + e^1) = 0.731; Binomial(4000) s.d. 0.007, so +- 0.03 is ~4 sigma
    assert abs(picks.mean().item() - math.e / (1 + math.e)) < 0.03
    with pytest.raises(ValueError, match="selection"):
        select_by_q(cand, q, "best", 1.0)


class _SumQ(nn.Module):
    """A stand-in critic whose value is the sum of the action's entries."""

    def target_min(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        return act.sum(dim=1)


def test_sfbc_acts_with_the_highest_q_candidate() -> None:
    module = TINY["sfbc"]().eval()
    module.critic = _SumQ()
    obs = torch.randn(3, OBS)
    out = module.act(obs, generator=torch.Generator().manual_seed(5), candidates=8, selection="argmax")
    # the same candidates again: the behaviour model sampled with the same seed
    rep = module.normalize_obs(obs).repeat_interleave(8, dim=0)
    s = module.sampling_defaults
    cand = module.actor_ema.sample(torch.zeros(24, ACT), solver=s["solver"], steps=s["steps"], condition=rep,
                                   temperature=s["temperature"],
                                   generator=torch.Generator().manual_seed(5)).x.clamp(-1, 1).reshape(3, 8, ACT)
    best = cand[torch.arange(3), cand.sum(2).argmax(1)]
    assert torch.allclose(out, best)
    assert torch.all(out.sum(1) >= cand.sum(2).max(1).values - 1e-6)


def test_cep_loss_equals_the_formula() -> None:
    f = torch.tensor([[1.0, 2.0, 3.0]])
    q = torch.tensor([[0.0, 1.0, -1.0]])
    beta = 2.0
    zq = sum(math.exp(beta * v) for v in (0.0, 1.0, -1.0))
    labels = [math.exp(beta * v) / zq for v in (0.0, 1.0, -1.0)]
    zf = sum(math.exp(v) for v in (1.0, 2.0, 3.0))
    expected = -sum(lab * (v - math.log(zf)) for lab, v in zip(labels, (1.0, 2.0, 3.0)))
    assert math.isclose(cep_loss(f, q, beta).item(), expected, rel_tol=1e-6)
    # the optimum: energies equal to beta Q up to a constant give the labels' entropy, the minimum
    entropy = -sum(lab * math.log(lab) for lab in labels)
    assert math.isclose(cep_loss(beta * q + 7.0, q, beta).item(), entropy, rel_tol=1e-6)
    assert cep_loss(f, q, beta).item() > entropy
    with pytest.raises(ValueError, match="batch, K"):
        cep_loss(f, q[:, :2], beta)


def test_in_support_value_is_the_softmax_mean() -> None:
    q = torch.tensor([[1.0, 3.0]])
    w = math.exp(3.0) / (math.exp(1.0) + math.exp(3.0))
    assert math.isclose(in_support_value(q, 1.0).item(), (1 - w) * 1.0 + w * 3.0, rel_tol=1e-6)
    assert math.isclose(in_support_value(q, 0.0).item(), 2.0, rel_tol=1e-6)  # beta 0: the plain mean


class _LinearEnergy(nn.Module):
    """``f(a, t, s) = c . a``: guidance should push actions along ``c``."""

    def __init__(self, c: torch.Tensor) -> None:
        super().__init__()
        self.c = c

    def forward(self, x: torch.Tensor, t: torch.Tensor, condition: torch.Tensor | None = None) -> torch.Tensor:
        return (x @ self.c)[:, None]


@pytest.mark.parametrize("solver", ["ddpm", "dpmsolver++2m"])
def test_energy_guidance_raises_the_energy(solver: str) -> None:
    torch.manual_seed(0)
    module = TINY["qgpo"]().eval()
    obs = torch.randn(256, OBS)

    def mean_energy(scale: float) -> float:
        acts = module.act(obs, generator=torch.Generator().manual_seed(1), solver=solver, steps=5,
                          guidance_scale=scale)
        t = torch.full((obs.shape[0],), module.actor.schedule.t_min)
        return module.energy(acts, t, module.normalize_obs(obs))[:, 0].mean().item()

    # the module's own (untrained) energy network: same noise, guided samples score higher
    assert mean_energy(5.0) > mean_energy(0.0)
    module.energy = _LinearEnergy(torch.tensor([1.0, -1.0]))
    e0, e1, e2 = mean_energy(0.0), mean_energy(0.5), mean_energy(2.0)
    assert e0 < e1 < e2, (e0, e1, e2)


def test_bad_options_are_rejected() -> None:
    with pytest.raises(ValueError, match="selection"):
        SfBC(OBS, ACT, sampling={"selection": "best"})
    with pytest.raises(ValueError, match="fake_actions.candidates"):
        QGPO(OBS, ACT, fake_actions={"candidates": 1})
    with pytest.raises(ValueError, match="unknown energy"):
        QGPO(OBS, ACT, energy={"widths": [8]})


# ---------------------------------------------------------------------- 2-process CPU DDP
def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _ddp_worker(rank: int, port: int, out: str) -> None:
    os.environ.update({"MASTER_ADDR": "127.0.0.1", "MASTER_PORT": str(port), "WORLD_SIZE": "2", "RANK": str(rank),
                       "LOCAL_RANK": str(rank), "NODE_RANK": "0"})
    torch.set_num_threads(1)
    import lightning as L

    from dmzoo.algos.offline_rl import ddp_strategy

    g = torch.Generator().manual_seed(0)
    obs = torch.randn(64, OBS, generator=g)
    rows = [{"obs": obs[i], "action": torch.tanh(obs[i, :ACT]), "reward": obs[i, :1], "next_obs": obs[i],
             "terminal": torch.zeros(1)} for i in range(64)]
    for name in ("sfbc", "qgpo"):  # one pair of processes for both: start-up dominates the cost
        torch.manual_seed(0)
        module = TINY[name]()
        module.ema_start = 2
        if rank == 0:
            torch.save({k: v.clone() for k, v in module.state_dict().items()}, Path(out) / f"{name}-init.pt")
        trainer = L.Trainer(accelerator="cpu", devices=2, strategy=ddp_strategy(),
                            max_steps=4 * len(module.optimizer_groups()), max_epochs=-1, logger=False,
                            enable_checkpointing=False, enable_progress_bar=False, enable_model_summary=False)
        trainer.fit(module, torch.utils.data.DataLoader(rows, batch_size=8, shuffle=True))
        torch.save({k: v.clone() for k, v in module.state_dict().items()}, Path(out) / f"{name}-rank{rank}.pt")


def test_ranks_stay_identical_under_ddp(tmp_path) -> None:
    ctx = mp.get_context("spawn")
    port = _free_port()
    procs = [ctx.Process(target=_ddp_worker, args=(r, port, str(tmp_path))) for r in range(2)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(timeout=240)
        assert p.exitcode == 0, f"rank process exited with {p.exitcode}"
    for name in ("sfbc", "qgpo"):
        a, b = torch.load(tmp_path / f"{name}-rank0.pt"), torch.load(tmp_path / f"{name}-rank1.pt")
        init = torch.load(tmp_path / f"{name}-init.pt")
        assert int(a["updates"]) == 4
        for key in a:
            assert torch.equal(a[key], b[key]), f"{name}: {key}"
        # not trivially equal: training moved the actor, its EMA copy, the target twin (and the energy)
        moved = ["actor.denoiser.out.weight", "actor_ema.denoiser.out.weight", "critic.q1_target.net.0.weight"]
        if name == "qgpo":
            moved.append("energy.net.0.weight")
        for key in moved:
            assert not torch.equal(a[key], init[key]), f"{name}: {key} did not change"
