"""Used by tests/callbacks/test_rollout_ddp.py: fits a tiny module with RolloutEvaluation under Lightning's ddp_fork (2 CPU processes, gloo).

Usage: python ddp_rollout_worker.py OUT_PREFIX. Each rank writes OUT_PREFIX.rank{r} (JSON).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import lightning.pytorch as pl
import torch
from torch import nn

sys.path.insert(0, str(Path(__file__).resolve().parent))
from toy_tasks import TOY_TASK, ScriptedAgent, register_toy  # noqa: E402

from dmzoo.callbacks.rollout import RolloutEvaluation  # noqa: E402


class Tiny(pl.LightningModule):
    def __init__(self) -> None:
        super().__init__()
        self.lin = nn.Linear(2, 1)

    def training_step(self, batch, batch_idx):
        (x,) = batch
        return self.lin(x).pow(2).mean()

    def configure_optimizers(self):
        return torch.optim.SGD(self.parameters(), lr=0.01)

    def make_agent(self):
        return ScriptedAgent()


class Report(pl.Callback):
    def __init__(self, rollout: RolloutEvaluation, out: str) -> None:
        self.rollout, self.out = rollout, out

    def on_fit_end(self, trainer, pl_module):
        res = self.rollout.last_result
        payload = {
            "rank": trainer.global_rank,
            "world": trainer.world_size,
            "summary": res.summary,
            "episodes": [r.episode for r in res.records],
            "best": self.rollout.best_score,
        }
        Path(f"{self.out}.rank{trainer.global_rank}").write_text(json.dumps(payload))


if __name__ == "__main__":
    register_toy()
    out = sys.argv[1]
    rollout = RolloutEvaluation(TOY_TASK, every_n_steps=2, episodes=7, num_envs=2, seed=4)
    data = torch.utils.data.TensorDataset(torch.randn(32, 2))
    trainer = pl.Trainer(
        max_steps=4, accelerator="cpu", devices=2, strategy="ddp_fork", logger=False,
        callbacks=[rollout, Report(rollout, out)], enable_checkpointing=False, enable_progress_bar=False,
        enable_model_summary=False,
    )
    trainer.fit(Tiny(), torch.utils.data.DataLoader(data, batch_size=4))
