"""DiffuserLite (Dong et al. 2024): coarse-to-fine plan refinement with rectified-flow levels.

Planning latency is the point. One long, dense plan (Diffuser: 64 candidates x 20 denoising steps
over every step of the horizon) is replaced by a *plan refinement process* over ``L`` levels:

* level 0 plans ``coarse_points`` waypoints ``jumps[0]`` steps apart from the current state
  (frozen), so it spans ``(coarse_points - 1) * jumps[0]`` environment steps; ``n_candidates``
  coarse plans are drawn and a critic on clean coarse plans keeps the best one;
* level ``l >= 1`` fills the *first* interval of level ``l - 1``: ``jumps[l-1] / jumps[l] + 1``
  points ``jumps[l]`` apart whose two endpoints are the consecutive waypoints of the level above,
  frozen by the inpainting mask. Only the first interval is refined, because only the next action
  is executed, so the cost per decision does not grow with the horizon;
* the finest level has ``jumps[-1] == 1``; an inverse dynamics model maps its first two states
  ``(s_t, s_{t+1})`` to the action.

Every level is its own :class:`~dmzoo.diffusion.RectifiedFlow` over short (5-9 point) state
sequences, sampled with very few Euler steps. Plans are state-only, in the space of the
observation normaliser. An optional goal inpainting (``goal_inpaint``) freezes some dimensions of
the last coarse waypoint to a goal read from the observation (PointMaze: the plan's ``x, y`` at
the horizon equals the observation's goal ``x, y``), trained with the same mask.

Training cuts every level's segments out of one trajectory segment of ``horizon + 1`` steps (the
``trajectory`` DataModule with ``horizon = plan_steps + 1`` and ``padding: none``): level 0 takes
every ``jumps[0]``-th row, a finer level a window of its span at a random offset, sub-sampled at
its jump. All losses (every level's flow, the critic, the inverse dynamics) are summed under one
optimizer; the EMA callback averages the weights used for planning and export.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Mapping, Sequence
from typing import Any

import lightning as L
import numpy as np
import torch
from torch import nn

from dmzoo.data.normalizers import make_normalizer
from dmzoo.diffusion import RectifiedFlow
from dmzoo.nn import InverseDynamics, build_denoiser
from dmzoo.nn.common import mlp

from .options import merged_options
from .registry import register_algorithm

SAMPLING_DEFAULTS: dict[str, Any] = {"solver": "euler", "steps": 2, "n_candidates": 16, "temperature": 1.0}
OPTIMIZER_DEFAULTS: dict[str, Any] = {"lr": 3e-4, "weight_decay": 0.0, "warmup_steps": 0, "schedule": "cosine",
                                      "total_steps": 1_000_000}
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
        raise ValueError(f"the finest level must have jump 1 (its first two states give the action), got {jumps}")
    for upper, lower in zip(jumps, jumps[1:]):
        if upper <= lower or upper % lower:
            raise ValueError(f"each jump must be a larger multiple of the next one, got {jumps}")
    if coarse_points < 2:
        raise ValueError(f"coarse_points must be >= 2, got {coarse_points}")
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


class DiffuserLiteAgent:
    """An evaluation agent: the planner with fixed sampling options and its own seeded generator."""

    n_obs_steps = 1
    n_action_steps = 1

    def __init__(self, planner: "DiffuserLite", seed: int = 0, **sampling: Any) -> None:
        self.planner = planner
        self.sampling = merged_options(planner.sampling_defaults, sampling, "sampling")
        self.generator = torch.Generator(device=planner.device).manual_seed(int(seed))

    def act(self, obs: Any) -> np.ndarray:
        return self.planner.act(obs, generator=self.generator, **self.sampling).cpu().numpy()


@register_algorithm("diffuser_lite")
class DiffuserLite(L.LightningModule):
    """Multi-level rectified-flow planner; see the module docstring.

    Args:
        obs_dim / action_dim: observation and action sizes (actions are taken to lie in ``[-1, 1]``).
        jumps: steps between consecutive points of each level, coarse to fine, ending in 1.
        coarse_points: waypoints of the coarse plan (including the current state).
        network / network_params: the denoiser of every level (``DiT1d`` by default; the flat MLP
            denoisers also work). ``x_dim`` and ``max_horizon`` follow from the shapes.
        critic / inverse_dynamics: MLP widths (``hidden_dim``, ``n_layers``).
        goal_inpaint: ``None``, or ``[obs_start, obs_stop, plan_start]``: observation dimensions
            ``obs_start:obs_stop`` hold a goal, frozen into plan dimensions ``plan_start:...`` of the
            last coarse waypoint (trained with the same mask).
        normalizer: kind of the state normaliser (``gaussian``, ``minmax``, ``cdf``).
        sampling: default options of :meth:`act` (``solver``, ``steps`` per level, ``n_candidates``,
            ``temperature``).
        optimizer: AdamW ``lr``, ``weight_decay``, ``warmup_steps``, ``schedule`` (cosine / constant)
            and ``total_steps`` (gradient iterations).
        seed: seeds the training noise (resume-exact per step).
    """

    datamodule = "trajectory"
    weight_averaging = "callback"

    def __init__(self, obs_dim: int, action_dim: int, jumps: Sequence[int] = (16, 4, 1), coarse_points: int = 9,
                 network: str = "DiT1d", network_params: Mapping[str, Any] | None = None,
                 critic: Mapping[str, Any] | None = None, inverse_dynamics: Mapping[str, Any] | None = None,
                 goal_inpaint: Sequence[int] | None = None, normalizer: str = "gaussian",
                 discount: float = 0.99, sampling: Mapping[str, Any] | None = None,
                 optimizer: Mapping[str, Any] | None = None, seed: int = 0) -> None:
        super().__init__()
        for name, value in (("obs_dim", obs_dim), ("action_dim", action_dim), ("coarse_points", coarse_points)):
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"{name} must be a positive int, got {value!r}")
        self.obs_dim, self.action_dim = obs_dim, action_dim
        self.jumps = [int(j) for j in jumps]
        self.coarse_points = int(coarse_points)
        self.points = level_points(self.jumps, self.coarse_points)
        self.plan_steps = (self.coarse_points - 1) * self.jumps[0]
        self.network = network
        self.network_params = merged_options(NETWORK_DEFAULTS, network_params, "network") \
            if network == "DiT1d" else dict(network_params or {})
        self.critic_params = merged_options(CRITIC_DEFAULTS, critic, "critic")
        self.invdyn_params = merged_options(INVDYN_DEFAULTS, inverse_dynamics, "inverse_dynamics")
        self.goal_inpaint = None if goal_inpaint is None else [int(v) for v in goal_inpaint]
        if self.goal_inpaint is not None:
            if len(self.goal_inpaint) != 3:
                raise ValueError(f"goal_inpaint must be [obs_start, obs_stop, plan_start], got {goal_inpaint!r}")
            start, stop, plan_start = self.goal_inpaint
            if not (0 <= start < stop <= obs_dim and 0 <= plan_start and plan_start + stop - start <= obs_dim):
                raise ValueError(f"goal_inpaint {self.goal_inpaint} does not fit obs_dim={obs_dim}")
        self.normalizer_kind = normalizer
        if not 0.0 <= discount <= 1.0:
            raise ValueError(f"discount must be in [0, 1], got {discount}")
        self.discount = float(discount)
        self.sampling_defaults = merged_options(SAMPLING_DEFAULTS, sampling, "sampling")
        self.optimizer_params = merged_options(OPTIMIZER_DEFAULTS, optimizer, "optimizer")
        if self.optimizer_params["schedule"] not in ("cosine", "constant"):
            raise ValueError(f"optimizer.schedule must be 'cosine' or 'constant', got "
                             f"{self.optimizer_params['schedule']!r}")
        self.seed = int(seed)
        self.save_hyperparameters(self.config_params())

        self.levels = nn.ModuleList(RectifiedFlow(self._denoiser(p)) for p in self.points)
        self.critic = mlp(self.points[0] * obs_dim, [self.critic_params["hidden_dim"]] * self.critic_params["n_layers"],
                          1, act="mish")
        self.inverse_dynamics = InverseDynamics(obs_dim, action_dim, hidden_dim=self.invdyn_params["hidden_dim"],
                                                n_layers=self.invdyn_params["n_layers"], tanh_output=True)
        self.obs_normalizer = make_normalizer(normalizer, feature_shape=obs_dim)
        # the critic regresses standardised values; the statistics are buffers (self-contained exports)
        self.register_buffer("value_mean", torch.zeros(()))
        self.register_buffer("value_std", torch.ones(()))
        self._noise = torch.Generator()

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
        """Plain-YAML constructor arguments (what an export's ``config.yaml`` stores)."""
        return {"obs_dim": self.obs_dim, "action_dim": self.action_dim, "jumps": list(self.jumps),
                "coarse_points": self.coarse_points, "network": self.network,
                "network_params": copy.deepcopy(self.network_params), "critic": dict(self.critic_params),
                "inverse_dynamics": dict(self.invdyn_params),
                "goal_inpaint": None if self.goal_inpaint is None else list(self.goal_inpaint),
                "normalizer": self.normalizer_kind, "discount": self.discount,
                "sampling": dict(self.sampling_defaults), "optimizer": dict(self.optimizer_params),
                "seed": self.seed}

    def fit_normalizers(self, datamodule: Any) -> None:
        """Fit the state normaliser on the training rows and the value statistics on the training segments."""
        rows = np.asarray(datamodule.training_rows("obs"), dtype=np.float64).reshape(-1, self.obs_dim)
        self.obs_normalizer.fit(rows)
        dataset = getattr(datamodule, "train_dataset", None)
        if dataset is not None and getattr(dataset, "has_returns", False):
            horizon = int(getattr(dataset, "horizon", 0))
            if horizon and horizon < self.plan_steps + 1:
                raise ValueError(f"the trajectory DataModule cuts {horizon}-step segments; DiffuserLite with jumps "
                                 f"{self.jumps} and {self.coarse_points} coarse points needs horizon >= "
                                 f"{self.plan_steps + 1} (set datamodule_params.horizon)")
            values = np.asarray(dataset.rtg, dtype=np.float64)[np.asarray(dataset.starts) + np.asarray(dataset.offsets)]
            self.value_mean.fill_(float(values.mean()))
            self.value_std.fill_(float(max(values.std(), 1e-6)))

    # ------------------------------------------------------------------ masks
    def level_mask(self, level: int, batch: int) -> torch.Tensor:
        """The frozen entries of a level's plan: the first point (level 0: the current state; and the goal
        dimensions of the last point with ``goal_inpaint``) or both endpoints (finer levels)."""
        mask = torch.zeros(batch, self.points[level], self.obs_dim, dtype=torch.bool, device=self.device)
        mask[:, 0] = True
        if level > 0:
            mask[:, -1] = True
        elif self.goal_inpaint is not None:
            start, stop, plan_start = self.goal_inpaint
            mask[:, -1, plan_start: plan_start + stop - start] = True
        return mask

    # ------------------------------------------------------------------ training
    def _step_generator(self) -> torch.Generator:
        rank = self.trainer.global_rank if self._trainer is not None else 0
        step = self.trainer.global_step if self._trainer is not None else 0
        # a fresh, deterministic stream per (seed, rank, step): resume-exact without saving RNG state
        return self._noise.manual_seed(((self.seed * 1_000_003 + rank) * 1_000_000_007 + step) % (2**63))

    def compute_losses(self, batch: Mapping[str, torch.Tensor],
                       generator: torch.Generator | None = None) -> dict[str, torch.Tensor]:
        """Per-level flow losses, the critic's and the inverse dynamics' losses, and their sum ``loss``."""
        obs = batch["obs"].float()
        if obs.dim() != 3 or obs.shape[2] != self.obs_dim:
            raise ValueError(f"batch obs must be (batch, horizon, {self.obs_dim}), got {tuple(obs.shape)}")
        if "mask" in batch and not bool(batch["mask"][:, : self.plan_steps + 1].all()):
            raise ValueError("DiffuserLite segments must lie inside their episodes: use datamodule padding 'none'")
        x = self.obs_normalizer.normalize(obs)
        segments = cut_level_segments(x, self.jumps, self.coarse_points, generator)
        losses: dict[str, torch.Tensor] = {}
        for level, (flow, seg) in enumerate(zip(self.levels, segments)):
            losses[f"level{level}_loss"] = flow.loss(seg, fix_mask=self.level_mask(level, seg.shape[0]),
                                                     generator=generator)
        if "value" in batch:
            target = (batch["value"].float().reshape(-1) - self.value_mean) / self.value_std
            losses["critic_loss"] = (self.critic(segments[0].flatten(1))[:, 0] - target).pow(2).mean()
        action = batch["action"].float()
        pred = self.inverse_dynamics(x[:, :-1].reshape(-1, self.obs_dim), x[:, 1:].reshape(-1, self.obs_dim))
        losses["invdyn_loss"] = (pred - action[:, :-1].reshape(-1, self.action_dim)).pow(2).mean()
        losses["loss"] = sum(losses.values())
        return losses

    def training_step(self, batch: Mapping[str, torch.Tensor], batch_idx: int) -> torch.Tensor:
        losses = self.compute_losses(batch, self._step_generator())
        for key, value in losses.items():
            self.log(f"train/{key}", value, prog_bar=key == "loss", batch_size=int(batch["obs"].shape[0]))
        return losses["loss"]

    def validation_step(self, batch: Mapping[str, torch.Tensor], batch_idx: int) -> torch.Tensor:
        loss = self.compute_losses(batch, torch.Generator().manual_seed(batch_idx))["loss"]
        self.log("val/loss", loss, prog_bar=True, sync_dist=True, batch_size=int(batch["obs"].shape[0]))
        return loss

    def configure_optimizers(self) -> Any:
        p = self.optimizer_params
        opt = torch.optim.AdamW(self.parameters(), lr=float(p["lr"]), weight_decay=float(p["weight_decay"]))
        warmup, total, kind = int(p["warmup_steps"]), max(int(p["total_steps"]), 1), p["schedule"]

        def factor(step: int) -> float:
            if step < warmup:
                return (step + 1) / warmup
            if kind == "constant":
                return 1.0
            return 0.5 * (1.0 + math.cos(math.pi * min((step - warmup) / max(total - warmup, 1), 1.0)))

        sched = torch.optim.lr_scheduler.LambdaLR(opt, factor)
        return {"optimizer": opt, "lr_scheduler": {"scheduler": sched, "interval": "step"}}

    # ------------------------------------------------------------------ planning
    def _as_obs(self, obs: Any) -> torch.Tensor:
        x = torch.as_tensor(np.asarray(obs) if not torch.is_tensor(obs) else obs, device=self.device).float()
        if x.dim() == 1:
            x = x[None]
        if x.dim() != 2 or x.shape[1] != self.obs_dim:
            raise ValueError(f"observations must be (batch, {self.obs_dim}), got {tuple(x.shape)}")
        return x

    def value(self, coarse: torch.Tensor) -> torch.Tensor:
        """The critic's value of normalised coarse plans ``(..., points_0, obs_dim)``, in return units."""
        flat = coarse.reshape(-1, self.points[0] * self.obs_dim)
        return (self.critic(flat)[:, 0] * self.value_std + self.value_mean).reshape(coarse.shape[:-2])

    @torch.no_grad()
    def plan(self, obs: Any, *, solver: str = "euler", steps: int | Sequence[int] = 2, n_candidates: int = 16,
             temperature: float = 1.0, generator: torch.Generator | None = None) -> list[torch.Tensor]:
        """The refined plans of every level, normalised: ``[(B, points_0, D), (B, points_1, D), ...]``.

        ``steps`` is the Euler step count of every level (an int, or one per level).
        """
        s = self.obs_normalizer.normalize(self._as_obs(obs))
        batch = s.shape[0]
        level_steps = [int(steps)] * len(self.points) if isinstance(steps, (int, np.integer)) else [int(k) for k in steps]
        if len(level_steps) != len(self.points):
            raise ValueError(f"steps must be an int or one per level ({len(self.points)}), got {steps!r}")
        if not isinstance(n_candidates, int) or n_candidates < 1:
            raise ValueError(f"n_candidates must be a positive int, got {n_candidates!r}")
        rows = batch * n_candidates
        prior = torch.zeros(rows, self.points[0], self.obs_dim, device=self.device)
        prior[:, 0] = s.repeat_interleave(n_candidates, 0)
        if self.goal_inpaint is not None:
            start, stop, plan_start = self.goal_inpaint
            raw = self._as_obs(obs).clone()
            raw[:, plan_start: plan_start + stop - start] = raw[:, start:stop]
            prior[:, -1] = self.obs_normalizer.normalize(raw).repeat_interleave(n_candidates, 0)
        coarse = self.levels[0].sample(prior, solver, level_steps[0], fix_mask=self.level_mask(0, rows),
                                       temperature=temperature, generator=generator).x
        coarse = coarse.reshape(batch, n_candidates, self.points[0], self.obs_dim)
        best = self.value(coarse).argmax(1) if n_candidates > 1 else torch.zeros(batch, dtype=torch.long,
                                                                                  device=self.device)
        plans = [coarse[torch.arange(batch, device=self.device), best]]
        for level in range(1, len(self.points)):
            upper = plans[-1]
            prior = torch.zeros(batch, self.points[level], self.obs_dim, device=self.device)
            prior[:, 0], prior[:, -1] = upper[:, 0], upper[:, 1]
            plans.append(self.levels[level].sample(prior, solver, level_steps[level],
                                                   fix_mask=self.level_mask(level, batch),
                                                   temperature=temperature, generator=generator).x)
        return plans

    @torch.no_grad()
    def act(self, obs: Any, generator: torch.Generator | None = None, **sampling: Any) -> torch.Tensor:
        """Actions ``(B, action_dim)`` in ``[-1, 1]``: inverse dynamics on the finest plan's first two states."""
        opts = merged_options(self.sampling_defaults, sampling, "sampling")
        fine = self.plan(obs, generator=generator, **opts)[-1]
        return self.inverse_dynamics(fine[:, 0], fine[:, 1]).clamp(-1.0, 1.0)

    def make_agent(self, seed: int = 0, **sampling: Any) -> DiffuserLiteAgent:
        """An evaluation agent with fixed sampling options and its own seeded generator."""
        return DiffuserLiteAgent(self, seed=seed, **sampling)
