"""ZooPush in a real Lightning run: EMA weights published every N steps and at the end, with the score."""

import lightning.pytorch as pl
import numpy as np
import pytest
import torch
from torch import nn
from torch.utils.data import DataLoader, TensorDataset

import dmzoo.zoo as dz
from dmzoo.algos import register_algorithm
from dmzoo.callbacks.ema import EMA
from dmzoo.callbacks.rollout import RolloutEvaluation
from dmzoo.callbacks.zoo_push import ZooPush

TASK = "pointmaze-umaze"


@register_algorithm("test-zoo-lit")
class LitPolicy(pl.LightningModule):
    """Regression from a 6-d observation to a 2-d action; acts with its linear map."""

    def __init__(self, width: int = 8):
        super().__init__()
        self.width = width
        self.net = nn.Sequential(nn.Linear(6, width), nn.Tanh(), nn.Linear(width, 2))

    def config_params(self):
        return {"width": self.width}

    def training_step(self, batch, batch_idx):
        x, y = batch
        return nn.functional.mse_loss(self.net(x), y)

    def configure_optimizers(self):
        return torch.optim.SGD(self.parameters(), lr=0.5)

    @torch.no_grad()
    def act(self, obs):
        return self.net(torch.as_tensor(np.asarray(obs), dtype=torch.float32)).clamp(-1, 1).numpy()


def _loader():
    g = torch.Generator().manual_seed(0)
    x = torch.randn(64, 6, generator=g)
    return DataLoader(TensorDataset(x, x[:, :2] * 0.5), batch_size=8)


def test_pushes_ema_weights_with_score(zoo):
    torch.manual_seed(0)
    model = LitPolicy()
    ema = EMA(max_decay=0.9, power=0.0)
    rollout = RolloutEvaluation(TASK, every_n_steps=3, episodes=2, max_episode_steps=4)
    push = ZooPush("lit", every_n_steps=3, task=TASK, training_command="pytest", tag="final")
    trainer = pl.Trainer(max_steps=6, callbacks=[ema, rollout, push], logger=False, enable_checkpointing=False,
                         enable_progress_bar=False, enable_model_summary=False, accelerator="cpu")
    trainer.fit(model, _loader())
    # steps 3 and 6; the end of training is step 6 again, so no third push
    assert [r.name for r in push.pushed] == ["lit", "lit"]
    assert zoo.revisions("lit") == [r.revision for r in push.pushed]
    assert zoo.refs("lit")["final"] == push.pushed[-1].revision
    loaded = dz.load("lit")
    ema_state = ema.averaged_state_dict(model)
    raw_state = model.state_dict()
    for k, v in loaded.state_dict().items():
        assert torch.equal(v, ema_state[k]), k
    assert any(not torch.equal(raw_state[k], ema_state[k]) for k in raw_state)  # the EMA is not the raw weights
    card = dz.read_card(push.pushed[-1].path)
    evaluation = card["dmzoo"]["evaluation"]
    assert evaluation["step"] == 6 and evaluation["episodes"] == 2
    assert evaluation["score"] == pytest.approx(rollout.last_result.summary["score"])
    assert "ema" in card["tags"] and card["dmzoo"]["training_command"] == "pytest"


def test_rejects_bad_options():
    with pytest.raises(ValueError, match="never push"):
        ZooPush("x", at_end=False)
    with pytest.raises(ValueError, match="invalid zoo name"):
        ZooPush("bad name")
