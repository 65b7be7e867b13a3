"""Behaviour cloning with an MLP: the baseline the diffusion policies must beat.

A deterministic policy ``a = tanh(MLP(s))`` regresses the dataset actions by mean squared error.
It is the best a unimodal, reward-blind imitator does on the same data and the same budget.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from dmzoo.nn.common import mlp

from .offline_rl import OfflineRLPolicy
from .registry import register_algorithm


@register_algorithm("bc")
class BC(OfflineRLPolicy):
    """MLP behaviour cloning.

    Args: ``hidden_dim`` / ``n_layers`` / ``act`` / ``dropout`` of the MLP; the rest as in
    :class:`~dmzoo.algos.offline_rl.OfflineRLPolicy` (``discount`` is unused).
    """

    def __init__(self, obs_dim: int, action_dim: int, hidden_dim: int = 256, n_layers: int = 2, act: str = "relu",
                 dropout: float = 0.0, discount: float = 0.99, optimizer: Mapping[str, Any] | None = None,
                 sampling: Mapping[str, Any] | None = None, seed: int = 0) -> None:
        super().__init__(obs_dim, action_dim, discount=discount, optimizer=optimizer, sampling=sampling, seed=seed)
        self.hidden_dim, self.n_layers, self.act_name, self.dropout = int(hidden_dim), int(n_layers), act, float(dropout)
        self.save_hyperparameters(self.config_params())
        self.policy = mlp(obs_dim, [self.hidden_dim] * self.n_layers, action_dim, act=act, dropout=self.dropout)

    def config_params(self) -> dict[str, Any]:
        return {**super().config_params(), "hidden_dim": self.hidden_dim, "n_layers": self.n_layers,
                "act": self.act_name, "dropout": self.dropout}

    def optimizer_groups(self) -> dict[str, Iterable[nn.Parameter]]:
        return {"policy": list(self.policy.parameters())}

    def update(self, batch: Mapping[str, torch.Tensor], generator: torch.Generator) -> dict[str, torch.Tensor]:
        (opt,) = self.optimizer_by_name().values()
        pred = torch.tanh(self.policy(self.normalize_obs(batch["obs"])))
        loss = F.mse_loss(pred, batch["action"].float())
        self.step_optimizer(opt, loss, self.policy.parameters())
        return {"bc_loss": loss.detach()}

    def sample_actions(self, obs: torch.Tensor, generator: torch.Generator | None = None,
                       **sampling: Any) -> torch.Tensor:
        return torch.tanh(self.policy(self.normalize_obs(obs)))
