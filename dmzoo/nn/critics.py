"""Critics and helpers for the RL algorithms: Q networks (twin, with target copies), a V network
(IQL's expectile value) and an inverse dynamics model ``a = I(s, s')`` (Decision Diffuser)."""

from __future__ import annotations

import copy

import torch
from torch import nn

from .common import mlp


def _check_pair(a: torch.Tensor, a_dim: int, b: torch.Tensor, b_dim: int, owner: str, names: tuple[str, str]) -> None:
    if a.dim() != 2 or a.shape[1] != a_dim or b.dim() != 2 or b.shape != (a.shape[0], b_dim):
        raise ValueError(
            f"{owner} expects {names[0]} (batch, {a_dim}) and {names[1]} (batch, {b_dim}), "
            f"got {tuple(a.shape)} and {tuple(b.shape)}"
        )


class QNetwork(nn.Module):
    """``Q(s, a)``: an MLP on ``[s, a]``; returns ``(batch,)``."""

    def __init__(self, obs_dim: int, act_dim: int, hidden_dim: int = 256, n_layers: int = 2, act: str = "mish", layer_norm: bool = False) -> None:
        super().__init__()
        self.obs_dim, self.act_dim = obs_dim, act_dim
        self.net = mlp(obs_dim + act_dim, [hidden_dim] * n_layers, 1, act=act, layer_norm=layer_norm)

    def forward(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        _check_pair(obs, self.obs_dim, act, self.act_dim, type(self).__name__, ("obs", "act"))
        return self.net(torch.cat([obs, act], dim=-1))[:, 0]


class TwinQ(nn.Module):
    """Two independent Q networks (clipped double Q-learning) and their target copies.

    The targets start equal to the online networks, take no gradients and follow them by Polyak
    averaging in :meth:`update_target`. They are submodules, so checkpoints keep them (a resumed
    run continues with the same targets).
    """

    def __init__(self, obs_dim: int, act_dim: int, hidden_dim: int = 256, n_layers: int = 2, act: str = "mish", layer_norm: bool = False) -> None:
        super().__init__()
        self.q1 = QNetwork(obs_dim, act_dim, hidden_dim, n_layers, act, layer_norm)
        self.q2 = QNetwork(obs_dim, act_dim, hidden_dim, n_layers, act, layer_norm)
        self.q1_target = copy.deepcopy(self.q1).requires_grad_(False)
        self.q2_target = copy.deepcopy(self.q2).requires_grad_(False)

    def forward(self, obs: torch.Tensor, act: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Both online estimates, each ``(batch,)``."""
        return self.q1(obs, act), self.q2(obs, act)

    def q_min(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        """The smaller online estimate (used to rank candidate actions)."""
        return torch.minimum(*self(obs, act))

    @torch.no_grad()
    def target(self, obs: torch.Tensor, act: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Both target estimates, each ``(batch,)``, without gradients."""
        return self.q1_target(obs, act), self.q2_target(obs, act)

    @torch.no_grad()
    def target_min(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        """The smaller target estimate (the TD target's bootstrap value)."""
        return torch.minimum(*self.target(obs, act))

    @torch.no_grad()
    def update_target(self, tau: float) -> None:
        """Polyak step ``target <- tau * online + (1 - tau) * target``."""
        if not 0.0 <= tau <= 1.0:
            raise ValueError(f"tau must be in [0, 1], got {tau}")
        for online, target in ((self.q1, self.q1_target), (self.q2, self.q2_target)):
            for p, p_target in zip(online.parameters(), target.parameters()):
                p_target.lerp_(p, tau)


class VNetwork(nn.Module):
    """``V(s)``: an MLP on the state; returns ``(batch,)``."""

    def __init__(self, obs_dim: int, hidden_dim: int = 256, n_layers: int = 2, act: str = "mish", layer_norm: bool = False) -> None:
        super().__init__()
        self.obs_dim = obs_dim
        self.net = mlp(obs_dim, [hidden_dim] * n_layers, 1, act=act, layer_norm=layer_norm)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        if obs.dim() != 2 or obs.shape[1] != self.obs_dim:
            raise ValueError(f"VNetwork expects obs (batch, {self.obs_dim}), got {tuple(obs.shape)}")
        return self.net(obs)[:, 0]


class InverseDynamics(nn.Module):
    """``a = I(s, s')``: the action that moves ``s`` to ``s'`` (Decision Diffuser plans states and
    recovers actions with it). ``tanh_output`` bounds actions to [-1, 1] (normalised actions)."""

    def __init__(
        self, obs_dim: int, act_dim: int, hidden_dim: int = 256, n_layers: int = 2, act: str = "relu",
        dropout: float = 0.0, tanh_output: bool = False,
    ) -> None:
        super().__init__()
        self.obs_dim, self.act_dim = obs_dim, act_dim
        self.net = mlp(2 * obs_dim, [hidden_dim] * n_layers, act_dim, act=act, dropout=dropout)
        self.tanh_output = tanh_output

    def forward(self, obs: torch.Tensor, next_obs: torch.Tensor) -> torch.Tensor:
        _check_pair(obs, self.obs_dim, next_obs, self.obs_dim, type(self).__name__, ("obs", "next_obs"))
        out = self.net(torch.cat([obs, next_obs], dim=-1))
        return torch.tanh(out) if self.tanh_output else out
