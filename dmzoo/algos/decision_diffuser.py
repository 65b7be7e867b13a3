"""Decision Diffuser (Ajay et al. 2023): return-conditioned state trajectories and inverse dynamics.

The diffusion model (``DiT1d``) generates state-only plans of ``horizon`` rows with the current
state (and goal columns) frozen, conditioned on the normalised return ``y`` (the segment's
discounted return-to-go to the end of the episode, min-max normalised over the training
segments to [0, 1]). The condition encoder drops ``y`` with probability ``condition.dropout``
at training, which trains the unconditional model classifier-free guidance needs; sampling
conditions on ``target_return`` with weight ``w_cfg``. One candidate per state; the action that
moves the plan's first state to its second comes from an inverse dynamics model
``a = I(s, s')`` trained on consecutive dataset states.

The diffusion loss weights the first predicted state (row 1) by ``next_obs_weight``: it is the one
the executed action is read from.
"""

from __future__ import annotations

import copy
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from dmzoo.diffusion import Guidance
from dmzoo.nn import InverseDynamics, build_condition_encoder, build_denoiser

from .options import merged_options
from .planner import PLANNER_SAMPLING_DEFAULTS, TrajectoryPlanner
from .registry import register_algorithm

CONDITION_DEFAULTS: dict[str, Any] = {"name": "fourier_scalar", "embed_dim": 128, "dropout": 0.25}
INVDYN_DEFAULTS: dict[str, Any] = {"hidden_dim": 256, "n_layers": 2, "act": "relu", "dropout": 0.0}


@register_algorithm("decision_diffuser")
class DecisionDiffuser(TrajectoryPlanner):
    """Decision Diffuser; see the module docstring.

    Args (beyond :class:`~dmzoo.algos.planner.TrajectoryPlanner`'s):
        condition: the return encoder: ``name`` (a condition-encoder registry name taking
            ``embed_dim``), ``embed_dim``, ``dropout`` (condition dropout for CFG), any other
            options of that encoder.
        inverse_dynamics: ``hidden_dim``, ``n_layers``, ``act``, ``dropout`` of ``I(s, s')``.
        next_obs_weight: diffusion-loss weight of the first predicted state.
        sampling: also ``w_cfg`` (guidance weight; 1 = conditional model alone) and
            ``target_return`` (normalised return to condition on; 1 = best training segment).
    """

    plans_actions = False
    default_network = "DiT1d"
    default_sampling: dict[str, Any] = {**PLANNER_SAMPLING_DEFAULTS, "solver": "ddim", "w_cfg": 1.2,
                                        "target_return": 0.9}

    def __init__(self, obs_dim: int, action_dim: int, horizon: int = 32, network: str | None = None,
                 network_params: Mapping[str, Any] | None = None, diffusion: Mapping[str, Any] | None = None,
                 condition: Mapping[str, Any] | None = None, inverse_dynamics: Mapping[str, Any] | None = None,
                 next_obs_weight: float = 10.0, goal_dims: Sequence[int] | None = None,
                 position_dims: Sequence[int] | None = None, normalizer: str = "minmax", action_steps: int = 1,
                 ema_decay: float = 0.995, ema_every: int = 1, ema_start: int = 1000, discount: float = 0.99,
                 optimizer: Mapping[str, Any] | None = None, sampling: Mapping[str, Any] | None = None,
                 seed: int = 0) -> None:
        super().__init__(obs_dim, action_dim, horizon=horizon, network=network, network_params=network_params,
                         diffusion=diffusion, goal_dims=goal_dims, position_dims=position_dims,
                         normalizer=normalizer, action_steps=action_steps, ema_decay=ema_decay,
                         ema_every=ema_every, ema_start=ema_start, discount=discount, optimizer=optimizer,
                         sampling=sampling, seed=seed)
        if next_obs_weight <= 0:
            raise ValueError(f"next_obs_weight must be > 0, got {next_obs_weight}")
        self.next_obs_weight = float(next_obs_weight)
        self.condition_params = {**CONDITION_DEFAULTS, **dict(condition or {})}
        self.invdyn_params = merged_options(INVDYN_DEFAULTS, inverse_dynamics, "inverse_dynamics")
        for reserved in ("x_dim", "max_horizon", "cond_dim"):
            if reserved in self.network_params:
                raise ValueError(f"network_params must not set {reserved!r}: it follows from the plan")
        self.save_hyperparameters(self.config_params())
        enc = dict(self.condition_params)
        encoder = build_condition_encoder(enc.pop("name"), **enc)
        denoiser = build_denoiser(self.network, x_dim=self.row_dim, max_horizon=self.horizon,
                                  cond_dim=int(encoder.embed_dim), **self.network_params)
        self.set_diffusion(denoiser, encoder)
        self.inverse_dynamics = InverseDynamics(obs_dim, action_dim, tanh_output=self.normalizer_kind == "minmax",
                                                **self.invdyn_params)
        weight = torch.ones(self.horizon, self.row_dim)
        weight[1] = self.next_obs_weight
        self.register_buffer("_loss_weight", weight, persistent=False)

    def config_params(self) -> dict[str, Any]:
        return {**super().config_params(), "condition": copy.deepcopy(self.condition_params),
                "inverse_dynamics": dict(self.invdyn_params), "next_obs_weight": self.next_obs_weight}

    # ------------------------------------------------------------------ hooks
    def loss_weight(self) -> torch.Tensor:
        return self._loss_weight

    def normalized_return(self, value: torch.Tensor) -> torch.Tensor:
        """A segment value mapped by the training range to [0, 1] (the condition ``y``)."""
        span = torch.clamp(self.value_max - self.value_min, min=1e-6)
        return (value.float().reshape(-1) - self.value_min) / span

    def training_condition(self, batch: Mapping[str, torch.Tensor]) -> torch.Tensor:
        if "value" not in batch:
            raise ValueError("Decision Diffuser conditions on batch['value']; the dataset has no rewards")
        return self.normalized_return(batch["value"])

    def sampling_condition(self, obs_n: torch.Tensor, opts: Mapping[str, Any]) -> torch.Tensor:
        return torch.full((obs_n.shape[0],), float(opts["target_return"]), device=obs_n.device)

    def guidance(self, opts: Mapping[str, Any]) -> Guidance | None:
        w = float(opts["w_cfg"])
        return Guidance(w_cfg=w) if w != 1.0 else None

    def head_groups(self) -> dict[str, Iterable[nn.Parameter]]:
        return {"inverse_dynamics": list(self.inverse_dynamics.parameters())}

    def update_heads(self, batch: Mapping[str, torch.Tensor], x0: torch.Tensor, generator: torch.Generator,
                     optimizers: Mapping[str, Any]) -> dict[str, torch.Tensor]:
        """Inverse dynamics on every consecutive pair of the segments (normalised states and actions)."""
        action_n = self.action_normalizer.normalize(batch["action"].float())
        s, s_next, a = x0[:, :-1], x0[:, 1:], action_n[:, :-1]
        valid = batch.get("mask")
        pred = self.inverse_dynamics(s.reshape(-1, self.obs_dim), s_next.reshape(-1, self.obs_dim))
        err = F.mse_loss(pred, a.reshape(-1, self.action_dim), reduction="none").mean(-1)
        if valid is not None:  # pairs whose next state is padding teach nothing
            keep = (valid[:, :-1] & valid[:, 1:]).reshape(-1).to(err.dtype)
            loss = (err * keep).sum() / keep.sum().clamp(min=1.0)
        else:
            loss = err.mean()
        self.step_optimizer(optimizers["inverse_dynamics"], loss, self.head_groups()["inverse_dynamics"])
        return {"invdyn_loss": loss.detach()}

    def plan_actions(self, plan: torch.Tensor) -> torch.Tensor:
        k = self.action_steps
        s, s_next = plan[:, :k], plan[:, 1: k + 1]
        a = self.inverse_dynamics(s.reshape(-1, self.obs_dim), s_next.reshape(-1, self.obs_dim))
        return self.action_normalizer.unnormalize(a.reshape(plan.shape[0], k, self.action_dim))
