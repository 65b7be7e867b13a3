"""DiffuserLite (Dong et al. 2024): coarse-to-fine plan refinement with rectified-flow levels.

Planning latency is the point. One long, dense plan (Diffuser: 64 candidates x 20 denoising steps
over every step of the horizon) is replaced by a *plan refinement process* over ``L`` levels:

* level 0 plans ``coarse_points`` waypoints ``jumps[0]`` steps apart from the current state
  (frozen), so it spans ``(coarse_points - 1) * jumps[0]`` environment steps; ``candidates``
  coarse plans are drawn and a critic on clean coarse plans keeps the best one;
* level ``l >= 1`` fills the *first* interval of level ``l - 1``: ``jumps[l-1] / jumps[l] + 1``
  points ``jumps[l]`` apart whose two endpoints are the consecutive waypoints of the level above,
  frozen by the inpainting mask. Only the first interval is refined, because only the next
  action(s) are executed, so the cost per decision does not grow with the horizon;
* the finest level has ``jumps[-1] == 1``; an inverse dynamics model maps consecutive states
  ``(s_t, s_{t+1})`` of it to the executed actions.

Every level is its own :class:`~dmzoo.diffusion.RectifiedFlow` over short (5-9 point) state
sequences, sampled with very few Euler steps (``steps`` for level 0, ``fine_steps`` below).

The planner is a :class:`~dmzoo.algos.planner.TrajectoryPlanner` whose "plan" is the coarse
level: it shares the normalisers, the inpainting mask (current state, goal columns in every row,
optional goal at the end), candidate ranking, the planning agent and warm start. A warm start
re-uses the previous coarse plan as it is (one executed step moves only ``1 / jumps[0]`` of a
coarse interval) noised to ``warm_start_level``; the finer levels are always sampled afresh.

Training cuts every level's segments out of one trajectory segment of ``plan_steps + 1`` rows
(the ``trajectory`` DataModule with ``horizon = plan_steps + 1`` and ``padding: none``): level 0
takes every ``jumps[0]``-th row, a finer level a window of its span at a random offset,
sub-sampled at its jump. All levels' flow losses share one optimizer; the critic and the inverse
dynamics model have their own. EMA copies of every level plan.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import torch
from torch import nn

from dmzoo.diffusion import RectifiedFlow
from dmzoo.nn import InverseDynamics, build_denoiser
from dmzoo.nn.common import mlp

from .offline_rl import frozen_copy, polyak_update
from .options import merged_options
from .planner import PLANNER_SAMPLING_DEFAULTS, Plan, TrajectoryPlanner
from .registry import register_algorithm

NETWORK_DEFAULTS: dict[str, Any] = {"d_model": 128, "n_heads": 4, "depth": 2, "emb_dim": 64}
CRITIC_DEFAULTS: dict[str, Any] = {"hidden_dim": 256, "n_layers": 2}
INVDYN_DEFAULTS: dict[str, Any] = {"hidden_dim": 256, "n_layers": 2}
_FLAT_NETS = ("DQL_MLP", "LNResnet", "Pearce_MLP")


def level_points(jumps: Sequence[int], coarse_points: int) -> list[int]:
    """Points per level: ``coarse_points`` at level 0, ``jumps[l-1] / jumps[l] + 1`` below (endpoints included)."""
    jumps = [int(j) for j in jumps]
    if not jumps or any(j < 1 for j in jumps):
        raise ValueError(f"jumps must be a non-empty list of positive ints, got {list(jumps)}")
    if jumps[-1] != 1:
        raise ValueError(f"the finest level must have jump 1 (its consecutive states give the actions), got {jumps}")
    for upper, lower in zip(jumps, jumps[1:]):
        if upper <= lower or upper % lower:
            raise ValueError(f"each jump must be a larger multiple of the next one, got {jumps}")
    if not isinstance(coarse_points, int) or coarse_points < 2:
        raise ValueError(f"coarse_points must be an int >= 2, got {coarse_points!r}")
    return [int(coarse_points)] + [upper // lower + 1 for upper, lower in zip(jumps, jumps[1:])]


def cut_level_segments(x: torch.Tensor, jumps: Sequence[int], coarse_points: int,
                       generator: torch.Generator | None = None) -> list[torch.Tensor]:
    """Every level's training segment from full segments ``x (B, T, D)`` with ``T >= plan steps + 1``.

    Level 0: rows ``0, j0, 2 j0, ...`` (``coarse_points`` of them). Level ``l >= 1``: rows
    ``k + j_l * i`` for ``i < points_l``, at a per-sample random offset ``k`` such that the window
    of ``j_{l-1}`` steps fits in the segment (the two endpoints are ``j_{l-1}`` steps apart, as two
    consecutive waypoints of the level above are).
    """
    points = level_points(jumps, coarse_points)
    steps = (coarse_points - 1) * int(jumps[0])
    if x.dim() != 3 or x.shape[1] < steps + 1:
        raise ValueError(f"segments must be (batch, >= {steps + 1}, dim) for jumps {list(jumps)} and "
                         f"{coarse_points} coarse points, got {tuple(x.shape)}")
    out = [x[:, : steps + 1 : int(jumps[0])]]
    batch = x.shape[0]
    for level in range(1, len(points)):
        span = int(jumps[level - 1])
        offset = torch.randint(0, x.shape[1] - span, (batch,), generator=generator).to(x.device)
        rows = offset[:, None] + int(jumps[level]) * torch.arange(points[level], device=x.device)
        out.append(torch.gather(x, 1, rows[:, :, None].expand(-1, -1, x.shape[2])))
    return out


@register_algorithm("diffuser_lite")
class DiffuserLite(TrajectoryPlanner):
    """Multi-level rectified-flow planner; see the module docstring.

    Args (beyond :class:`~dmzoo.algos.planner.TrajectoryPlanner`'s, whose ``horizon`` is
    ``coarse_points`` here and whose diffusion options do not apply):
        jumps: steps between consecutive points of each level, coarse to fine, ending in 1.
        coarse_points: waypoints of the coarse plan (including the current state).
        network / network_params: the denoiser of every level (``DiT1d`` by default; the flat MLP
            denoisers ``LNResnet``, ``DQL_MLP``, ``Pearce_MLP`` also work); ``x_dim`` and
            ``max_horizon`` follow from the shapes.
        critic / inverse_dynamics: MLP widths (``hidden_dim``, ``n_layers``).
        action_steps: actions executed per plan, read off the finest level (at most its length - 1).
        sampling: ``solver`` (``euler``), ``steps`` (level 0), ``fine_steps`` (finer levels; ``None``:
            as ``steps``), ``candidates``, ``temperature`` and the base's warm-start / goal options.
    """

    plans_actions = False
    default_network = "DiT1d"
    default_sampling: dict[str, Any] = {**PLANNER_SAMPLING_DEFAULTS, "solver": "euler", "steps": 3,
                                        "fine_steps": None, "candidates": 16, "temperature": 1.0,
                                        "warm_start_level": 0.5, "warm_start_steps": 1}

    def __init__(self, obs_dim: int, action_dim: int, jumps: Sequence[int] = (16, 4, 1), coarse_points: int = 9,
                 network: str | None = None, network_params: Mapping[str, Any] | None = None,
                 critic: Mapping[str, Any] | None = None, inverse_dynamics: Mapping[str, Any] | None = None,
                 goal_dims: Sequence[int] | None = None, position_dims: Sequence[int] | None = None,
                 normalizer: str = "minmax", action_steps: int = 1, ema_decay: float = 0.995, ema_every: int = 1,
                 ema_start: int = 1000, discount: float = 0.99, optimizer: Mapping[str, Any] | None = None,
                 sampling: Mapping[str, Any] | None = None, seed: int = 0) -> None:
        self.jumps = [int(j) for j in jumps]
        self.points = level_points(self.jumps, coarse_points)
        if not isinstance(action_steps, int) or not 1 <= action_steps < self.points[-1]:
            raise ValueError(f"action_steps must be an int in [1, {self.points[-1] - 1}] (the finest level has "
                             f"{self.points[-1]} points), got {action_steps!r}")
        super().__init__(obs_dim, action_dim, horizon=int(coarse_points), network=network,
                         network_params=network_params, goal_dims=goal_dims, position_dims=position_dims,
                         normalizer=normalizer, action_steps=action_steps, ema_decay=ema_decay, ema_every=ema_every,
                         ema_start=ema_start, discount=discount, optimizer=optimizer, sampling=sampling, seed=seed)
        self.coarse_points = int(coarse_points)
        self.plan_steps = (self.coarse_points - 1) * self.jumps[0]
        if self.network in ("DiT1d", "DiT"):
            self.network_params = merged_options(NETWORK_DEFAULTS, network_params, "network")
        self.critic_params = merged_options(CRITIC_DEFAULTS, critic, "critic")
        self.invdyn_params = merged_options(INVDYN_DEFAULTS, inverse_dynamics, "inverse_dynamics")
        if self.sampling_defaults["solver"] != "euler":
            raise ValueError(f"DiffuserLite's rectified flows sample with 'euler', got {self.sampling_defaults['solver']!r}")
        self.save_hyperparameters(self.config_params())

        clip = 1.0 if normalizer == "minmax" else None
        flows = [RectifiedFlow(self._denoiser(p), x_min=-clip if clip else None, x_max=clip) for p in self.points]
        # level 0 is the base's plan model (ranking, warm start, EMA); the finer levels sit beside it
        self.model, self.model_ema = flows[0], frozen_copy(flows[0])
        self.fine_levels = nn.ModuleList(flows[1:])
        self.fine_levels_ema = nn.ModuleList(frozen_copy(f) for f in flows[1:])
        hidden = [self.critic_params["hidden_dim"]] * self.critic_params["n_layers"]
        self.critic = mlp(self.points[0] * obs_dim, hidden, 1, act="mish")
        self.inverse_dynamics = InverseDynamics(obs_dim, action_dim, hidden_dim=self.invdyn_params["hidden_dim"],
                                                n_layers=self.invdyn_params["n_layers"], tanh_output=True)
        for level in range(1, len(self.points)):
            self.register_buffer(f"_fine_mask{level}", self.level_mask(level), persistent=False)

    def _denoiser(self, points: int) -> nn.Module:
        params = dict(self.network_params)
        for reserved in ("x_dim", "max_horizon", "cond_dim"):
            if reserved in params:
                raise ValueError(f"network_params must not set {reserved!r}: it follows from the plan's shape")
        if self.network in ("DiT1d", "DiT"):
            return build_denoiser(self.network, x_dim=self.obs_dim, max_horizon=points, **params)
        if self.network in _FLAT_NETS:
            return build_denoiser(self.network, x_dim=points * self.obs_dim, **params)
        raise ValueError(f"network {self.network!r} cannot denoise {points}-point plans; use DiT1d or one of "
                         f"{list(_FLAT_NETS)}")

    # ------------------------------------------------------------------ config / data
    def config_params(self) -> dict[str, Any]:
        params = super().config_params()
        for key in ("horizon", "diffusion"):  # the coarse plan length is coarse_points; flows take no VP options
            params.pop(key)
        return {**params, "jumps": list(self.jumps), "coarse_points": self.coarse_points,
                "critic": dict(self.critic_params), "inverse_dynamics": dict(self.invdyn_params)}

    def fit_normalizers(self, datamodule: Any) -> None:
        dataset = getattr(datamodule, "train_dataset", None)
        horizon = int(getattr(dataset, "horizon", 0) or 0)
        if horizon and horizon < self.plan_steps + 1:
            raise ValueError(f"the trajectory DataModule cuts {horizon}-step segments; DiffuserLite with jumps "
                             f"{self.jumps} and {self.coarse_points} coarse points needs horizon >= "
                             f"{self.plan_steps + 1} (set datamodule_params.horizon)")
        super().fit_normalizers(datamodule)

    # ------------------------------------------------------------------ masks
    def level_mask(self, level: int) -> torch.Tensor:
        """``(points, obs_dim)`` bool frozen entries of a level: level 0 as the base's training mask (first
        state, goal columns); finer levels both endpoints and the goal columns."""
        if level == 0:
            return self.fix_mask(goal_at_end=False)
        mask = torch.zeros(self.points[level], self.obs_dim, dtype=torch.bool)
        mask[0], mask[-1] = True, True
        if self.goal_dims:
            mask[:, self.goal_dims] = True
        return mask

    # ------------------------------------------------------------------ training
    def head_groups(self) -> dict[str, Iterable[nn.Parameter]]:
        return {"critic": list(self.critic.parameters()), "inverse_dynamics": list(self.inverse_dynamics.parameters())}

    def optimizer_groups(self) -> dict[str, Iterable[nn.Parameter]]:
        return {"diffusion": list(self.model.parameters()) + list(self.fine_levels.parameters()), **self.head_groups()}

    def compute_losses(self, batch: Mapping[str, torch.Tensor],
                       generator: torch.Generator | None = None) -> dict[str, torch.Tensor]:
        """Per-level flow losses (and their sum ``diffusion_loss``), the critic's and the inverse dynamics'."""
        obs = batch["obs"]
        if obs.dim() != 3 or obs.shape[2] != self.obs_dim or obs.shape[1] < self.plan_steps + 1:
            raise ValueError(f"batch obs must be (batch, >= {self.plan_steps + 1}, {self.obs_dim}), got "
                             f"{tuple(obs.shape)}")
        if "mask" in batch and not bool(batch["mask"][:, : self.plan_steps + 1].all()):
            raise ValueError("DiffuserLite segments must lie inside their episodes: use datamodule padding 'none'")
        x = self.obs_normalizer.normalize(obs.float())
        segments = cut_level_segments(x, self.jumps, self.coarse_points, generator)
        losses: dict[str, torch.Tensor] = {}
        for level, (flow, seg) in enumerate(zip([self.model, *self.fine_levels], segments)):
            mask = self.train_mask if level == 0 else getattr(self, f"_fine_mask{level}")
            losses[f"level{level}_loss"] = flow.loss(seg, fix_mask=mask, generator=generator)
        losses["diffusion_loss"] = sum(losses.values())
        if "value" not in batch:
            raise ValueError("DiffuserLite trains its critic on batch['value']; the dataset has no rewards")
        target = (batch["value"].float().reshape(-1) - self.value_mean) / self.value_std
        losses["critic_loss"] = (self.critic(segments[0].flatten(1))[:, 0] - target).pow(2).mean()
        action = self.action_normalizer.normalize(batch["action"][:, : self.plan_steps].float())
        pred = self.inverse_dynamics(x[:, : self.plan_steps].reshape(-1, self.obs_dim),
                                     x[:, 1: self.plan_steps + 1].reshape(-1, self.obs_dim))
        losses["invdyn_loss"] = (pred - action.reshape(-1, self.action_dim)).pow(2).mean()
        return losses

    def update(self, batch: Mapping[str, torch.Tensor], generator: torch.Generator) -> dict[str, torch.Tensor]:
        opt, groups = self.optimizer_by_name(), self.optimizer_groups()
        losses = self.compute_losses(batch, generator)
        for name, key in (("diffusion", "diffusion_loss"), ("critic", "critic_loss"),
                          ("inverse_dynamics", "invdyn_loss")):
            self.step_optimizer(opt[name], losses[key], groups[name])
        self.update_slow_copies()
        return {k: v.detach() for k, v in losses.items()}

    def update_slow_copies(self) -> None:
        super().update_slow_copies()
        n = int(self.updates) + 1
        if n % self.ema_every == 0:
            tau = 1.0 if n < self.ema_start else 1.0 - self.ema_decay
            for ema, online in zip(self.fine_levels_ema, self.fine_levels):
                polyak_update(ema, online, tau)

    # ------------------------------------------------------------------ planning
    def _check_sampling(self, opts: Mapping[str, Any]) -> None:
        super()._check_sampling(opts)
        fine = opts["fine_steps"]
        if fine is not None and (not isinstance(fine, int) or fine < 1):
            raise ValueError(f"fine_steps must be a positive int or None, got {fine!r}")

    def score_candidates(self, plans: torch.Tensor, opts: Mapping[str, Any]) -> torch.Tensor | None:
        """The critic's standardised value of clean coarse plans (``None`` with one candidate)."""
        if int(opts["candidates"]) == 1:
            return None
        return self.critic(plans.reshape(plans.shape[0], -1))[:, 0]

    def predicted_value(self, coarse: torch.Tensor) -> torch.Tensor:
        """The critic's estimate of normalised coarse plans ``(B, points_0, obs_dim)`` in return units."""
        with torch.no_grad():
            return self.critic(coarse.reshape(coarse.shape[0], -1))[:, 0] * self.value_std + self.value_mean

    def shift_plan(self, plan: torch.Tensor) -> torch.Tensor:
        """Warm start keeps the previous coarse plan (its first row is re-imposed from the new state)."""
        return plan

    @torch.no_grad()
    def refine(self, coarse: torch.Tensor, steps: int | None = None, temperature: float | None = None,
               generator: torch.Generator | None = None) -> list[torch.Tensor]:
        """The finer levels' plans for chosen normalised coarse plans ``(B, points_0, D)``: each fills the
        first interval of the level above; returns ``[coarse, level 1, ..., finest]``."""
        opts = self.sampling_defaults
        steps = int(steps if steps is not None else (opts["fine_steps"] or opts["steps"]))
        temperature = float(opts["temperature"] if temperature is None else temperature)
        plans = [coarse]
        for level, flow in enumerate(self.fine_levels_ema, start=1):
            upper = plans[-1]
            prior = torch.zeros(upper.shape[0], self.points[level], self.obs_dim, device=upper.device,
                                dtype=upper.dtype)
            prior[:, 0], prior[:, -1] = upper[:, 0], upper[:, 1]
            if self.goal_dims:
                prior[:, :, self.goal_dims] = upper[:, :1, self.goal_dims]
            plans.append(flow.sample(prior, "euler", steps, fix_mask=getattr(self, f"_fine_mask{level}"),
                                     temperature=temperature, generator=generator).x)
        return plans

    def plan(self, obs: Any, generator: torch.Generator | None = None, previous: torch.Tensor | None = None,
             previous_mask: torch.Tensor | None = None, **sampling: Any) -> Plan:
        # the base calls plan_actions(best coarse plan) without the sampling options; the finer levels
        # need them (steps, temperature, generator), so they are held for the duration of the call
        opts = merged_options(self.sampling_defaults, sampling, "sampling")
        self._refine_call = (opts["fine_steps"] or opts["steps"], opts["temperature"], generator)
        try:
            return super().plan(obs, generator=generator, previous=previous, previous_mask=previous_mask, **sampling)
        finally:
            self._refine_call = None

    def plan_actions(self, plan: torch.Tensor) -> torch.Tensor:
        """Refine the chosen coarse plan down to the finest level and read ``action_steps`` actions off it
        with the inverse dynamics model."""
        steps, temperature, generator = getattr(self, "_refine_call", None) or (None, None, None)
        fine = self.refine(plan, steps=steps, temperature=temperature, generator=generator)[-1]
        k = self.action_steps
        pred = self.inverse_dynamics(fine[:, :k].reshape(-1, self.obs_dim), fine[:, 1: k + 1].reshape(-1, self.obs_dim))
        return self.action_normalizer.unnormalize(pred.reshape(-1, k, self.action_dim))
