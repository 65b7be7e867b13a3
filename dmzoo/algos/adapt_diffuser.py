"""AdaptDiffuser (Liang et al. 2023): Diffuser that evolves on its own filtered plans.

The planner is Diffuser unchanged (same network, value guidance, candidate ranking, inference).
What AdaptDiffuser adds is the *discriminator* of the self-evolution rounds
(:mod:`dmzoo.algos.adapt_rounds`): synthetic trajectories drawn with the guided planner are kept
only when they are

* **dynamically consistent**: a one-step dynamics model ``f(s, a) -> s' - s`` trained on the real
  transitions (in normalised units) explains every step of the plan: the largest per-step error
  (root mean square over the state columns that are not goal columns) stays below a threshold;
* **good enough**: the value head's return estimate of the plan clears a threshold.

A reward model ``r(s, a)`` trained beside them labels the kept plans, so a round can write them
as episodes with rewards into a new store. The heads train with Diffuser's (one extra optimizer,
``discriminator``); they are part of the checkpoint and the export.

Fine-tuning in a round trains the diffusion model alone (:attr:`AdaptDiffuser.heads_frozen`): the
value head that guides and the discriminator that filters stay what the real data made them,
so the model is never judged by heads fitted to its own samples.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import torch
from torch import nn

from dmzoo.nn.common import mlp

from .diffuser import Diffuser
from .options import merged_options
from .registry import register_algorithm

DISCRIMINATOR_DEFAULTS: dict[str, Any] = {"hidden_dim": 256, "n_layers": 2}


@register_algorithm("adapt_diffuser")
class AdaptDiffuser(Diffuser):
    """Diffuser with the self-evolution discriminator heads; see the module docstring.

    Args (beyond :class:`~dmzoo.algos.diffuser.Diffuser`'s):
        discriminator: widths of the dynamics and reward MLPs (``hidden_dim``, ``n_layers``).
    """

    def __init__(self, obs_dim: int, action_dim: int, horizon: int = 32, network: str | None = None,
                 network_params: Mapping[str, Any] | None = None, diffusion: Mapping[str, Any] | None = None,
                 value: Mapping[str, Any] | None = None, action_weight: float = 10.0,
                 discriminator: Mapping[str, Any] | None = None,
                 goal_dims: Sequence[int] | None = None, position_dims: Sequence[int] | None = None,
                 normalizer: str = "minmax", action_steps: int = 1, ema_decay: float = 0.995, ema_every: int = 1,
                 ema_start: int = 1000, discount: float = 0.99, optimizer: Mapping[str, Any] | None = None,
                 sampling: Mapping[str, Any] | None = None, seed: int = 0) -> None:
        self.discriminator_params = merged_options(DISCRIMINATOR_DEFAULTS, discriminator, "discriminator")
        super().__init__(obs_dim, action_dim, horizon=horizon, network=network, network_params=network_params,
                         diffusion=diffusion, value=value, action_weight=action_weight, goal_dims=goal_dims,
                         position_dims=position_dims, normalizer=normalizer, action_steps=action_steps,
                         ema_decay=ema_decay, ema_every=ema_every, ema_start=ema_start, discount=discount,
                         optimizer=optimizer, sampling=sampling, seed=seed)
        hidden = [int(self.discriminator_params["hidden_dim"])] * int(self.discriminator_params["n_layers"])
        self.dynamics = mlp(obs_dim + action_dim, hidden, obs_dim, act="mish")
        self.reward_model = mlp(obs_dim + action_dim, hidden, 1, act="mish")
        # state columns the dynamics error is measured on: the goal columns are frozen copies, not dynamics
        free = torch.ones(obs_dim, dtype=torch.bool)
        free[self.goal_dims] = False
        self.register_buffer("_dynamic_columns", free, persistent=False)
        self.heads_frozen = False  # set by the self-evolution rounds while fine-tuning

    def optimizer_groups(self) -> dict[str, Iterable[nn.Parameter]]:
        if self.heads_frozen:  # one optimizer step per batch: the diffusion model's
            return {"diffusion": list(self.model.parameters())}
        return super().optimizer_groups()

    def config_params(self) -> dict[str, Any]:
        return {**super().config_params(), "discriminator": dict(self.discriminator_params)}

    # ------------------------------------------------------------------ discriminator heads
    def head_groups(self) -> dict[str, Iterable[nn.Parameter]]:
        return {**super().head_groups(),
                "discriminator": list(self.dynamics.parameters()) + list(self.reward_model.parameters())}

    def _split(self, plans: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return plans[..., : self.obs_dim], plans[..., self.obs_dim:]

    def dynamics_residual(self, plans: torch.Tensor) -> torch.Tensor:
        """``(B, H-1, obs_dim)``: ``s_{t+1} - s_t - f(s_t, a_t)`` of normalised plans ``(B, H, row_dim)``."""
        s, a = self._split(plans)
        pred = self.dynamics(torch.cat([s[:, :-1], a[:, :-1]], dim=-1))
        return s[:, 1:] - s[:, :-1] - pred

    def dynamics_error(self, plans: torch.Tensor, valid: torch.Tensor | None = None) -> torch.Tensor:
        """``(B,)`` the largest per-step RMS dynamics error over the non-goal state columns (steps whose
        ``valid`` (B, H) flag is false on either end are skipped)."""
        with torch.no_grad():
            res = self.dynamics_residual(plans)[..., self._dynamic_columns]
            err = res.pow(2).mean(-1).sqrt()
            if valid is not None:
                ok = (valid[:, 1:] & valid[:, :-1]).to(err.device)
                err = torch.where(ok, err, torch.zeros_like(err))
            return err.amax(dim=1)

    def predicted_rewards(self, plans: torch.Tensor) -> torch.Tensor:
        """``(B, H)`` rewards of normalised plans by the reward model, in the dataset's units."""
        with torch.no_grad():
            return self.reward_model(plans)[..., 0]

    def update_heads(self, batch: Mapping[str, torch.Tensor], x0: torch.Tensor, generator: torch.Generator,
                     optimizers: Mapping[str, Any]) -> dict[str, torch.Tensor]:
        if self.heads_frozen:
            return {}
        logs = super().update_heads(batch, x0, generator, optimizers)
        res = self.dynamics_residual(x0)  # (B, H-1, D)
        step_ok = torch.ones(res.shape[:2], dtype=torch.bool, device=res.device)
        if "mask" in batch:  # zero-padded rows past an episode's end are not transitions
            m = batch["mask"].to(res.device).bool()
            step_ok = m[:, 1:] & m[:, :-1]
        w = step_ok.to(res.dtype)[..., None]
        dyn_loss = (res[..., self._dynamic_columns].pow(2) * w).sum() / (w.sum() * int(self._dynamic_columns.sum())
                                                                          ).clamp_min(1.0)
        r_pred = self.reward_model(x0)[..., 0]
        rew_ok = torch.ones_like(r_pred) if "mask" not in batch else batch["mask"].to(r_pred.device).to(r_pred.dtype)
        rew_loss = ((r_pred - batch["reward"].to(r_pred.device).float()).pow(2) * rew_ok).sum() / rew_ok.sum().clamp_min(1.0)
        self.step_optimizer(optimizers["discriminator"], dyn_loss + rew_loss, self.head_groups()["discriminator"])
        logs.update({"dynamics_loss": dyn_loss.detach(), "reward_loss": rew_loss.detach()})
        return logs
