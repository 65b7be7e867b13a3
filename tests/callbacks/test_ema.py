"""EMA callback: the warm-up schedule, the average itself, swapping, and exact continuation after a resume."""

from __future__ import annotations

import lightning as L
import pytest
import torch

from dmzoo.callbacks import EMA


class Line(L.LightningModule):
    """One weight trained by SGD on a fixed target; its trajectory is easy to average by hand."""

    def __init__(self) -> None:
        super().__init__()
        self.w = torch.nn.Parameter(torch.zeros(3))
        self.register_buffer("scale", torch.full((3,), 2.0))

    def training_step(self, batch, batch_idx):
        return ((self.w - batch[0]) ** 2).sum()

    def configure_optimizers(self):
        return torch.optim.SGD(self.parameters(), lr=0.1)


def loader(n: int = 6) -> torch.utils.data.DataLoader:
    return torch.utils.data.DataLoader(torch.utils.data.TensorDataset(torch.ones(n, 3)), batch_size=1)


def fit(module: L.LightningModule, ema: EMA, steps: int, tmp_path, ckpt: str | None = None) -> L.Trainer:
    trainer = L.Trainer(max_steps=steps, callbacks=[ema], logger=False, enable_progress_bar=False,
                        enable_model_summary=False, enable_checkpointing=False, default_root_dir=str(tmp_path))
    trainer.fit(module, loader(), ckpt_path=ckpt)
    return trainer


def test_decay_schedule_matches_the_formula() -> None:
    ema = EMA(max_decay=0.999, power=0.75, inv_gamma=1.0)
    for step in (1, 10, 1000):
        assert ema.decay(step) == pytest.approx(min(1 - (1 + step) ** -0.75, 0.999))
    assert EMA(max_decay=0.99, power=0.0).decay(1) == 0.99
    with pytest.raises(ValueError, match="max_decay"):
        EMA(max_decay=1.0)


def test_average_follows_the_hand_computed_recursion(tmp_path) -> None:
    module, ema = Line(), EMA(max_decay=0.9, power=0.5)
    # SGD on (w - 1)^2 with lr 0.1: w_k = 1 - 0.8^k; EMA: a_k = d_k a_{k-1} + (1 - d_k) w_k, a_0 = w_0 = 0
    expected = torch.zeros(3)
    for k in range(1, 6):
        d = min(1 - (1 + k) ** -0.5, 0.9)
        expected = d * expected + (1 - d) * (1 - 0.8**k)
    fit(module, ema, 5, tmp_path)
    assert torch.allclose(ema.shadow["w"], expected, atol=1e-6)
    state = ema.averaged_state_dict(module)
    assert torch.allclose(state["w"], expected, atol=1e-6) and torch.equal(state["scale"], module.scale)
    trained = module.w.detach().clone()
    with ema.averaged_weights(module):
        assert torch.allclose(module.w, expected, atol=1e-6)
    assert torch.equal(module.w, trained)


def test_resume_continues_the_same_average(tmp_path) -> None:
    straight_module, straight = Line(), EMA(max_decay=0.95)
    fit(straight_module, straight, 6, tmp_path / "a")

    first_module, first = Line(), EMA(max_decay=0.95)
    trainer = fit(first_module, first, 3, tmp_path / "b")
    trainer.save_checkpoint(tmp_path / "mid.ckpt")
    resumed_module, resumed = Line(), EMA(max_decay=0.95)
    fit(resumed_module, resumed, 6, tmp_path / "c", ckpt=str(tmp_path / "mid.ckpt"))
    assert torch.equal(resumed.shadow["w"], straight.shadow["w"])
    assert resumed.num_updates == straight.num_updates == 6
