"""Diffuser (Janner et al. 2022): value-guided inpainting of state-action trajectories.

The diffusion model (``Janner_UNet1d``) learns ``p(x)`` over plans ``x = [s, a]`` of ``horizon``
rows; the current state (and, for goal-reaching tasks, the goal columns) is frozen by the mask.
A value head ``J(x_t, t)`` (``HalfJannerUNet1d``) regresses the standardised value of the noisy
plan: the discounted return-to-go from the plan's first step to the end of the *episode* (the
paper's footnote in appendix D: the code of the original works conditions on the episodic
return, not on the return inside the horizon). Sampling follows ``grad J`` with weight ``w_cg``
(classifier guidance), draws ``candidates`` plans per state, ranks them by ``J(x_0, 0)`` and
executes the first action(s) of the best one.

The diffusion loss weights the first action by ``action_weight`` (10 in Diffuser): it is the one
the agent executes.
"""

from __future__ import annotations

import copy
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import torch
from torch import nn

from dmzoo.diffusion import Guidance
from dmzoo.nn import build_classifier, build_denoiser

from .networks import unet_divisor
from .planner import PLANNER_SAMPLING_DEFAULTS, TrajectoryPlanner
from .registry import register_algorithm

VALUE_DEFAULTS: dict[str, Any] = {"name": "HalfJannerUNet1d", "params": {"model_dim": 32, "emb_dim": 32,
                                                                         "dim_mult": [1, 2, 4, 8], "kernel_size": 3}}


@register_algorithm("diffuser")
class Diffuser(TrajectoryPlanner):
    """Diffuser; see the module docstring.

    Args (beyond :class:`~dmzoo.algos.planner.TrajectoryPlanner`'s):
        value: the value head, ``{"name": classifier registry name, "params": {...}}``
            (``x_dim`` and ``horizon`` follow from the plan layout).
        action_weight: diffusion-loss weight of the first action.
        sampling: also ``w_cg`` (classifier-guidance weight; 0 samples the behaviour prior) and
            ``candidates`` (64 in the paper).
    """

    plans_actions = True
    default_network = "Janner_UNet1d"
    default_sampling: dict[str, Any] = {**PLANNER_SAMPLING_DEFAULTS, "candidates": 64, "w_cg": 0.1}

    def __init__(self, obs_dim: int, action_dim: int, horizon: int = 32, network: str | None = None,
                 network_params: Mapping[str, Any] | None = None, diffusion: Mapping[str, Any] | None = None,
                 value: Mapping[str, Any] | None = None, action_weight: float = 10.0,
                 goal_dims: Sequence[int] | None = None, position_dims: Sequence[int] | None = None,
                 normalizer: str = "minmax", action_steps: int = 1, ema_decay: float = 0.995, ema_every: int = 1,
                 ema_start: int = 1000, discount: float = 0.99, optimizer: Mapping[str, Any] | None = None,
                 sampling: Mapping[str, Any] | None = None, seed: int = 0) -> None:
        super().__init__(obs_dim, action_dim, horizon=horizon, network=network, network_params=network_params,
                         diffusion=diffusion, goal_dims=goal_dims, position_dims=position_dims,
                         normalizer=normalizer, action_steps=action_steps, ema_decay=ema_decay,
                         ema_every=ema_every, ema_start=ema_start, discount=discount, optimizer=optimizer,
                         sampling=sampling, seed=seed)
        if action_weight <= 0:
            raise ValueError(f"action_weight must be > 0, got {action_weight}")
        self.action_weight = float(action_weight)
        value = dict(value or {})
        self.value_params = {"name": value.pop("name", VALUE_DEFAULTS["name"]),
                             "params": dict(value.pop("params", VALUE_DEFAULTS["params"]))}
        if value:
            raise ValueError(f"unknown value option(s) {sorted(value)}; expected 'name' and 'params'")
        for reserved in ("x_dim", "horizon", "max_horizon", "out_dim"):
            if reserved in self.network_params or reserved in self.value_params["params"]:
                raise ValueError(f"network_params / value.params must not set {reserved!r}: it follows from the plan")
        div = unet_divisor(self.network_params) if "UNet" in self.network else 1
        if horizon % div:
            raise ValueError(f"{self.network} with dim_mult={self.network_params.get('dim_mult', [1, 2, 4])} needs a "
                             f"horizon divisible by {div}, got {horizon}")
        self.save_hyperparameters(self.config_params())
        self.set_diffusion(build_denoiser(self.network, x_dim=self.row_dim, **self.network_params))
        self.value_fn = build_classifier(self.value_params["name"], x_dim=self.row_dim, horizon=self.horizon,
                                         **self.value_params["params"])
        weight = torch.ones(self.horizon, self.row_dim)
        weight[0, obs_dim:] = self.action_weight
        self.register_buffer("_loss_weight", weight, persistent=False)

    def config_params(self) -> dict[str, Any]:
        return {**super().config_params(), "value": copy.deepcopy(self.value_params),
                "action_weight": self.action_weight}

    # ------------------------------------------------------------------ hooks
    def loss_weight(self) -> torch.Tensor:
        return self._loss_weight

    def head_groups(self) -> dict[str, Iterable[nn.Parameter]]:
        return {"value": list(self.value_fn.parameters())}

    def standardized_value(self, value: torch.Tensor) -> torch.Tensor:
        """The value head's regression target: the segment value standardised by the training statistics."""
        return (value.float().reshape(-1) - self.value_mean) / self.value_std

    def update_heads(self, batch: Mapping[str, torch.Tensor], x0: torch.Tensor, generator: torch.Generator,
                     optimizers: Mapping[str, Any]) -> dict[str, torch.Tensor]:
        if "value" not in batch:
            raise ValueError("Diffuser trains its value head on batch['value']; the dataset has no rewards")
        xt, t_in = self.noisy(x0, generator)
        loss = self.value_fn.loss(xt, t_in, self.standardized_value(batch["value"]))
        self.step_optimizer(optimizers["value"], loss, self.head_groups()["value"])
        return {"value_loss": loss.detach()}

    def guidance(self, opts: Mapping[str, Any]) -> Guidance | None:
        w = float(opts["w_cg"])
        return Guidance(classifier=self.value_fn, w_cg=w) if w != 0.0 else None

    def score_candidates(self, plans: torch.Tensor, opts: Mapping[str, Any]) -> torch.Tensor | None:
        """``J(x_0, 0)``: the value head on the finished plans."""
        if int(opts["candidates"]) == 1:
            return None
        return self.value_fn.log_prob(plans, self.clean_time(plans.shape[0]))

    def predicted_value(self, plans: torch.Tensor) -> torch.Tensor:
        """The value head's estimate of finished normalised plans, in the dataset's return units."""
        with torch.no_grad():
            z = self.value_fn.log_prob(plans, self.clean_time(plans.shape[0]))
        return z * self.value_std + self.value_mean

