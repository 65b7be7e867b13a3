"""RolloutEvaluation: logs the summary, keeps the best score, swaps EMA weights and leaves training unchanged."""

from __future__ import annotations

import sys
from pathlib import Path

import lightning.pytorch as pl
import numpy as np
import pytest
import torch
from lightning.pytorch.loggers import Logger
from torch import nn

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "envs"))
from toy_tasks import TOY_TASK, register_toy  # noqa: E402

from dmzoo.callbacks.rollout import RolloutEvaluation  # noqa: E402


class NoisyRegressor(pl.LightningModule):
    """Dropout in training and random actions in act(), so both draw from the global RNGs."""

    def __init__(self) -> None:
        super().__init__()
        self.net = nn.Sequential(nn.Linear(4, 16), nn.Dropout(0.3), nn.Linear(16, 1))
        self.acted_with: list[float] = []

    def training_step(self, batch, batch_idx):
        x, y = batch
        return nn.functional.mse_loss(self.net(x), y)

    def configure_optimizers(self):
        return torch.optim.SGD(self.parameters(), lr=0.05)

    def make_agent(self, scale: float = 1.0):
        module = self

        class _Agent:
            def act(self, obs):
                module.acted_with.append(float(module.net[2].bias))
                noise = torch.randn(obs.shape[0], 1).numpy() + np.random.randn(obs.shape[0], 1)
                return scale * (obs[:, :1] + 0.01 * noise)

        return _Agent()


class MemoryLogger(Logger):
    def __init__(self) -> None:
        super().__init__()
        self.rows: list[tuple[int, dict]] = []

    @property
    def name(self):
        return "memory"

    @property
    def version(self):
        return 0

    def log_hyperparams(self, params, *args, **kwargs):
        pass

    def log_metrics(self, metrics, step=None):
        self.rows.append((step, dict(metrics)))


def _loader():
    g = torch.Generator().manual_seed(0)
    x = torch.randn(64, 4, generator=g)
    y = x.sum(dim=1, keepdim=True)
    return torch.utils.data.DataLoader(torch.utils.data.TensorDataset(x, y), batch_size=8, shuffle=True)


def _train(callbacks, logger=None, steps=6):
    pl.seed_everything(123, workers=True)
    model = NoisyRegressor()
    trainer = pl.Trainer(
        max_steps=steps, accelerator="cpu", devices=1, logger=logger or False, callbacks=callbacks,
        enable_checkpointing=False, enable_progress_bar=False, enable_model_summary=False,
    )
    trainer.fit(model, _loader())
    return model, trainer


@pytest.fixture(autouse=True)
def toy_task():
    register_toy()


def test_callback_does_not_perturb_training():
    plain, _ = _train([])
    cb = RolloutEvaluation(TOY_TASK, every_n_steps=2, episodes=3, num_envs=2, sampling={"scale": 1.0})
    evaluated, _ = _train([cb])
    assert cb._last_step == 6 and len(evaluated.acted_with) > 0
    for a, b in zip(plain.state_dict().values(), evaluated.state_dict().values(), strict=True):
        assert torch.equal(a, b)


def test_the_weight_check_is_sensitive_to_rng_use(monkeypatch):
    # negative control: without restoring the RNG state the rollout's draws change training
    import contextlib

    import dmzoo.callbacks.rollout as rollout

    monkeypatch.setattr(rollout, "preserved_rng_state", contextlib.nullcontext)
    plain, _ = _train([])
    cb = RolloutEvaluation(TOY_TASK, every_n_steps=2, episodes=3, num_envs=2)
    evaluated, _ = _train([cb])
    assert not all(torch.equal(a, b) for a, b in zip(plain.state_dict().values(), evaluated.state_dict().values()))


def test_callback_logs_summary_and_best_score():
    logger = MemoryLogger()
    cb = RolloutEvaluation(TOY_TASK, every_n_steps=3, at_end=True, episodes=4, num_envs=2, seed=7)
    _, trainer = _train([cb], logger=logger)
    steps = [s for s, m in logger.rows if "eval/score" in m]
    assert steps == [3, 6]  # the final evaluation is not repeated at step 6
    last = [m for s, m in logger.rows if "eval/score" in m][-1]
    for key in ("eval/score", "eval/score_ci_low", "eval/success_rate", "eval/latency_ms", "eval/best_score"):
        assert key in last
    assert last["eval/episodes"] == 4.0
    scores = [m["eval/score"] for s, m in logger.rows if "eval/score" in m]
    assert cb.best_score == max(scores)
    assert float(trainer.callback_metrics["eval/best_score"]) == pytest.approx(max(scores))
    assert cb.state_dict()["best_step"] in (3, 6)


def test_evaluation_is_reproducible_across_runs():
    a = RolloutEvaluation(TOY_TASK, at_end=True, episodes=3, seed=1)
    b = RolloutEvaluation(TOY_TASK, at_end=True, episodes=3, seed=1)
    _train([a])
    _train([b])
    assert a.last_result.records == b.last_result.records


def test_ema_weights_are_used_for_the_rollout():
    from lightning.pytorch.callbacks import EMAWeightAveraging

    class Probe(pl.Callback):
        """Records the live and averaged bias right before the rollout at the same step."""

        def on_train_batch_end(self, trainer, pl_module, *args):
            self.live = float(pl_module.net[2].bias.detach())
            self.averaged = float(ema._average_model.module.net[2].bias.detach())

    ema, probe = EMAWeightAveraging(decay=0.5), Probe()
    cb = RolloutEvaluation(TOY_TASK, at_end=False, every_n_steps=4, episodes=1)
    model, _ = _train([ema, probe, cb], steps=4)
    assert cb._last_step == 4
    assert probe.live != pytest.approx(probe.averaged)
    assert model.acted_with[0] == pytest.approx(probe.averaged)


def test_bad_options_are_rejected():
    with pytest.raises(ValueError, match="unknown task"):
        RolloutEvaluation("no-such-task")
    with pytest.raises(ValueError, match="never evaluate"):
        RolloutEvaluation(TOY_TASK, every_n_steps=None, at_end=False)


def test_ema_swap_is_undone_after_the_rollout():
    from lightning.pytorch.callbacks import EMAWeightAveraging

    plain, _ = _train([EMAWeightAveraging(decay=0.5)], steps=5)
    cb = RolloutEvaluation(TOY_TASK, every_n_steps=2, at_end=False, episodes=2)
    evaluated, _ = _train([EMAWeightAveraging(decay=0.5), cb], steps=5)
    for a, b in zip(plain.state_dict().values(), evaluated.state_dict().values(), strict=True):
        assert torch.equal(a, b)
