"""Offline-RL algorithms (BC, DQL, EDP, IDQL, SfBC, QGPO): learning on a tiny batch, candidate selection, EDP's
one-step action, resume-exactness and export (the 2-process DDP test is in test_offline_rl_ddp.py)."""

from __future__ import annotations

import math

import lightning as L
import pytest
import torch

from dmzoo.algos.bc import BC
from dmzoo.algos.dql import DQL, pick_by_q
from dmzoo.algos.edp import EDP
from dmzoo.algos.export import load_export, save_export
from dmzoo.algos.idql import IDQL, candidate_weights, select_candidates
from dmzoo.algos.offline_rl import expectile_loss
from dmzoo.algos.qgpo import QGPO
from dmzoo.algos.sfbc import SfBC

OBS, ACT = 4, 2
SFBC_NET = {"emb_dim": 16, "hidden_dims": [32, 16]}  # SfBC_UNet widths of SfBC's and QGPO's behaviour models
FAST = {"lr": 3e-3, "schedule": "constant"}  # a few dozen iterations must show learning
TINY = {
    "bc": lambda: BC(OBS, ACT, hidden_dim=32, optimizer=FAST),
    "dql": lambda: DQL(OBS, ACT, network_params={"hidden_dim": 32, "n_layers": 2}, critic={"hidden_dim": 32}, optimizer=FAST,
                       ema_start=4, ema_every=1),
    "edp": lambda: EDP(OBS, ACT, network_params={"hidden_dim": 32, "n_layers": 2}, critic={"hidden_dim": 32}, optimizer=FAST,
                       diffusion={"discrete_steps": 50}, train_sampling={"steps": 3}, ema_start=4, ema_every=1),
    "idql": lambda: IDQL(OBS, ACT, network_params={"hidden_dim": 32, "n_blocks": 1}, critic={"hidden_dim": 32}, optimizer=FAST,
                         ema_start=4),
    "sfbc": lambda: SfBC(OBS, ACT, network_params=SFBC_NET, critic={"hidden_dim": 32}, optimizer=FAST, ema_start=4),
    "qgpo": lambda: QGPO(OBS, ACT, network_params=SFBC_NET, critic={"hidden_dim": 32},
                         energy={"emb_dim": 16, "hidden_dims": [32, 32]}, optimizer=FAST, ema_start=4,
                         fake_actions={"candidates": 4, "steps": 2}, sampling={"steps": 3}),
}
LOSSES = {"bc": ["bc_loss"], "dql": ["critic_loss", "bc_loss"], "edp": ["critic_loss", "bc_loss"],
          "idql": ["value_loss", "critic_loss", "bc_loss"], "sfbc": ["value_loss", "critic_loss", "bc_loss"],
          "qgpo": ["critic_loss", "bc_loss"]}  # QGPO's CEP loss: see test_sfbc_qgpo.py


class TransitionRows(torch.utils.data.Dataset):
    """A fixed synthetic transition set: actions depend on the state, rewards on the action."""

    def __init__(self, n: int = 64, seed: int = 0) -> None:
        g = torch.Generator().manual_seed(seed)
        self.obs = torch.randn(n, OBS, generator=g)
        self.action = torch.tanh(self.obs[:, :ACT] + 0.1 * torch.randn(n, ACT, generator=g))
        self.reward = -(self.action - 0.5).pow(2).sum(1, keepdim=True)
        self.next_obs = self.obs + 0.1 * torch.randn(n, OBS, generator=g)
        self.terminal = torch.zeros(n, 1)

    def __len__(self) -> int:
        return self.obs.shape[0]

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        return {k: getattr(self, k)[i] for k in ("obs", "action", "reward", "next_obs", "terminal")}


def loader(batch_size: int = 64, n: int = 64) -> torch.utils.data.DataLoader:
    return torch.utils.data.DataLoader(TransitionRows(n), batch_size=batch_size, shuffle=False, drop_last=True)


class Record(L.Callback):
    def __init__(self) -> None:
        self.rows: list[dict[str, float]] = []

    def on_train_batch_end(self, trainer, pl_module, *args) -> None:
        self.rows.append({k.split("/")[-1]: float(v) for k, v in trainer.callback_metrics.items()})


def fit(module: L.LightningModule, iterations: int, callbacks=(), ckpt_path=None, root=None, n: int = 64,
        batch_size: int = 64) -> L.Trainer:
    n_opt = len(module.optimizer_groups())
    trainer = L.Trainer(accelerator="cpu", devices=1, max_steps=iterations * n_opt, max_epochs=-1, logger=False,
                        enable_checkpointing=False, enable_progress_bar=False, enable_model_summary=False,
                        callbacks=list(callbacks), default_root_dir=root)
    trainer.fit(module, loader(batch_size, n), ckpt_path=ckpt_path)
    return trainer


@pytest.mark.parametrize("name", sorted(TINY))
def test_losses_improve_on_a_tiny_batch(name: str) -> None:
    torch.manual_seed(0)
    module = TINY[name]()
    rec = Record()
    fit(module, 60, [rec])
    assert int(module.updates) == 60  # one iteration per batch, whatever global_step counts
    for key in LOSSES[name]:
        first = sum(r[key] for r in rec.rows[:5]) / 5
        last = sum(r[key] for r in rec.rows[-5:]) / 5
        # measured on this set: every ratio last/first is below 0.4 (SfBC's and QGPO's below 0.25)
        assert last < 0.7 * first, f"{name} {key}: {first:.4f} -> {last:.4f}"


@pytest.mark.parametrize("name", sorted(TINY))
def test_resume_reproduces_the_straight_run(name: str, tmp_path) -> None:
    torch.manual_seed(0)
    straight = TINY[name]()
    # One batch per epoch: Lightning restarts a plain DataLoader from its first batch on resume, so the
    # data order is the same either way and the test checks the module's own state (optimizers, EMA,
    # targets, counters, noise streams).
    fit(straight, 8, n=32, batch_size=32)
    torch.manual_seed(0)  # the same initial weights
    first = TINY[name]()
    trainer = fit(first, 4, n=32, batch_size=32)
    ckpt = tmp_path / "half.ckpt"
    trainer.save_checkpoint(ckpt)
    resumed = TINY[name]()
    fit(resumed, 8, ckpt_path=str(ckpt), n=32, batch_size=32)
    assert int(resumed.updates) == 8
    a, b = straight.state_dict(), resumed.state_dict()
    assert a.keys() == b.keys()
    for key in a:
        assert torch.equal(a[key], b[key]), key


def test_idql_argmax_picks_the_highest_weighted_candidate() -> None:
    cand = torch.arange(5.0).reshape(1, 5, 1).repeat(2, 1, 1)
    adv = torch.tensor([[-1.0, 0.5, 2.0, -3.0, 0.1], [0.3, -0.2, -0.1, 0.2, -5.0]])
    w = candidate_weights(adv, "expectile", 0.7, 1.0)
    assert torch.equal(w, torch.tensor([[0.3, 0.7, 0.7, 0.3, 0.7], [0.7, 0.3, 0.3, 0.7, 0.3]]))
    # positive-advantage candidates share the top weight; the larger advantage breaks the tie
    assert select_candidates(cand, w, adv, "argmax")[:, 0].tolist() == [2.0, 0.0]
    ws = candidate_weights(adv, "softmax", 0.7, 3.0)
    assert torch.allclose(ws / ws.sum(1, keepdim=True), torch.softmax(3.0 * adv, 1))
    assert select_candidates(cand, ws, adv, "argmax")[:, 0].tolist() == [2.0, 0.0]


def test_idql_sampling_follows_the_weights() -> None:
    cand = torch.tensor([[[0.0], [1.0]]]).repeat(4000, 1, 1)
    adv = torch.tensor([[-1.0, 1.0]]).repeat(4000, 1)
    w = candidate_weights(adv, "expectile", 0.7, 1.0)
    picks = select_candidates(cand, w, adv, "sample", torch.Generator().manual_seed(0))[:, 0]
    # Binomial(4000, 0.7): standard deviation 29, so +- 0.03 is about 4 sigma
    assert abs(picks.mean().item() - 0.7) < 0.03


def test_dql_selection_by_q() -> None:
    cand = torch.tensor([[[0.0], [1.0], [2.0]]])
    assert pick_by_q(cand, torch.tensor([[0.1, 3.0, -1.0]]), "argmax").item() == 1.0
    with pytest.raises(ValueError, match="selection"):
        pick_by_q(cand, torch.zeros(1, 3), "best")


@pytest.mark.parametrize("prediction", ["noise", "data"])
def test_edp_one_step_action_is_the_data_prediction(prediction: str) -> None:
    module = EDP(OBS, ACT, network_params={"hidden_dim": 16, "n_layers": 1},
                 diffusion={"discrete_steps": 100, "prediction": prediction})
    action = torch.rand(32, ACT) * 2 - 1
    obs = torch.randn(32, OBS)
    p = EDP.approximate(module.actor, action, obs, torch.Generator().manual_seed(0))
    # VP marginal: alpha^2 + sigma^2 = 1 and x_t = alpha a + sigma eps
    assert torch.allclose(p["alpha"] ** 2 + p["sigma"] ** 2, torch.ones_like(p["alpha"]), atol=1e-5)
    assert torch.allclose(p["xt"], p["alpha"] * action + p["sigma"] * p["eps"], atol=1e-6)
    expected = p["out"] if prediction == "data" else (p["xt"] - p["sigma"] * p["out"]) / p["alpha"]
    assert torch.allclose(p["a0"], expected.clamp(-1, 1))
    # a perfect noise prediction recovers the dataset action exactly
    if prediction == "noise":
        from dmzoo.algos.edp import one_step_action

        exact = one_step_action(module.actor, p["xt"], p["eps"], p["alpha"], p["sigma"])
        assert torch.allclose(exact, action, atol=1e-4)


def test_expectile_loss_matches_the_definition() -> None:
    diff = torch.tensor([-2.0, 1.0, 3.0])
    assert math.isclose(expectile_loss(diff, 0.7).item(), (0.3 * 4 + 0.7 * 1 + 0.7 * 9) / 3, rel_tol=1e-6)


@pytest.mark.parametrize("name", sorted(TINY))
def test_act_bounds_and_export_roundtrip(name: str, tmp_path) -> None:
    module = TINY[name]().eval()
    obs = torch.randn(3, OBS) * 5
    opts = {} if name == "bc" else {"candidates": 4}
    out = module.act(obs, generator=torch.Generator().manual_seed(1), **opts)
    assert out.shape == (3, ACT) and out.abs().max() <= 1.0
    save_export(module, tmp_path / "m")
    again = load_export(tmp_path / "m")
    out2 = again.act(obs, generator=torch.Generator().manual_seed(1), **opts)
    assert torch.equal(out, out2)
    with pytest.raises(ValueError, match="unknown sampling"):
        module.act(obs, solverr="ddim")
