"""Shared base of the diffusion planners (Diffuser, Decision Diffuser, and the planners built on them).

A planner generates a whole trajectory of ``horizon`` rows by inpainting and acts on it.
:class:`TrajectoryPlanner` settles what every planner shares:

* **Layout.** A plan is ``(batch, horizon, row_dim)``; a row is ``[state, action]``
  (``plans_actions = True``, Diffuser) or ``[state]`` (``False``, Decision Diffuser). Everything
  the diffusion model sees is normalised; the normalisers (and the value statistics) are buffers,
  so checkpoints and exports are self-contained.
* **Inpainting mask** (1 = frozen): the first row's state is the current observation; the
  ``goal_dims`` columns of the state (a goal that is part of the observation, as in the
  goal-reaching mazes) are frozen to the current goal in every row, which makes the model a
  goal-conditioned trajectory model trained and sampled through the mask alone; optionally
  (``goal_at_end``) the ``position_dims`` of the last row are frozen to the goal, Diffuser's
  Maze2D conditioning. Training freezes the same entries (minus the end goal, which is a
  sampling-time constraint) and the loss skips them.
* **Candidates and ranking.** ``candidates`` plans per observation; a subclass scores them
  (:meth:`score_candidates`, e.g. Diffuser's value head); the highest score is executed.
* **Actions.** The first ``action_steps`` actions of the chosen plan (:meth:`plan_actions`:
  read from the plan, or recovered by an inverse dynamics model).
* **Warm start** (paper 4.2): the previous decision's chosen plan, shifted by the executed
  steps, is noised to ``warm_start_level`` and denoised in ``warm_start_steps`` solver steps
  instead of a full sampling run. :class:`PlannerAgent` keeps that plan per environment and
  forgets it when the environment starts a new episode (``reset(mask)``).
* **Training** is manual optimisation (:class:`~dmzoo.algos.offline_rl.OfflineRLPolicy`: resume-exact
  noise, DDP-correct EMA): one diffusion loss on normalised plans per batch, then the subclass's
  heads (:meth:`update_heads`), then the EMA copy of the diffusion model, which is what plans.

Subclass API (what DiffuserLite / AdaptDiffuser build on):

* call :meth:`set_diffusion` once in ``__init__`` with the denoiser and optional condition encoder;
* ``plans_actions`` (class attribute), ``default_network``, ``default_sampling`` (must hold every
  key of :data:`PLANNER_SAMPLING_DEFAULTS`; add algorithm keys such as ``w_cg``);
* override :meth:`loss_weight`, :meth:`training_condition`, :meth:`sampling_condition`,
  :meth:`guidance`, :meth:`score_candidates`, :meth:`plan_actions`, :meth:`update_heads`,
  :meth:`head_groups`, :meth:`config_params` as needed.
"""

from __future__ import annotations

import copy
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import nn

from dmzoo.data.normalizers import make_normalizer
from dmzoo.diffusion import Guidance, VPDiffusion, WarmStart

from .offline_rl import OfflineRLPolicy, frozen_copy, polyak_update
from .options import merged_options, pick_rows

PLANNER_DIFFUSION_DEFAULTS: dict[str, Any] = {"schedule": "cosine", "discrete_steps": 20, "prediction": "data"}
PLANNER_SAMPLING_DEFAULTS: dict[str, Any] = {
    "solver": "ddpm", "steps": 20, "temperature": 0.5, "candidates": 1, "warm_start": False,
    "warm_start_level": 0.4, "warm_start_steps": 4, "goal_at_end": False,
}


@dataclass
class Plan:
    """The result of one planning call.

    ``actions``: ``(B, action_steps, action_dim)`` in environment units, clipped to [-1, 1];
    ``trajectory``: the chosen plan ``(B, H, row_dim)``, normalised (what a warm start re-uses);
    ``states``: its states ``(B, H, obs_dim)`` in environment units; ``candidates``: all plans
    ``(B, N, H, row_dim)``, normalised; ``scores``: their ranking scores ``(B, N)`` (``None`` when
    not ranked); ``index``: the chosen candidate per row; ``nfe``: network calls of the sampler.
    """

    actions: torch.Tensor
    trajectory: torch.Tensor
    states: torch.Tensor
    candidates: torch.Tensor
    scores: torch.Tensor | None
    index: torch.Tensor
    nfe: int


def segment_values(dataset: Any) -> np.ndarray:
    """The value target (discounted return-to-go from the first step) of every segment of a
    :class:`~dmzoo.data.trajectory.TrajectoryDataset`, without gathering the segments."""
    if not getattr(dataset, "has_returns", False):
        raise ValueError("the trajectory dataset has no rewards; planners need a store with a 'reward' key")
    first = np.minimum(dataset.starts + np.maximum(dataset.offsets, 0), dataset.ends - 1)
    return np.asarray(dataset.rtg, dtype=np.float64)[first]


class PlannerAgent:
    """An evaluation agent over a planner: fixed sampling options, its own generator, and per
    environment the previous plan for warm starts (cleared by :meth:`reset`)."""

    def __init__(self, planner: "TrajectoryPlanner", seed: int = 0, **sampling: Any) -> None:
        self.planner = planner
        self.sampling = merged_options(planner.sampling_defaults, sampling, "sampling")
        self.n_obs_steps = 1
        self.n_action_steps = planner.action_steps
        self.generator = torch.Generator(device=planner.device).manual_seed(int(seed))
        self.previous: torch.Tensor | None = None
        self.valid: torch.Tensor | None = None
        self.last_plan: Plan | None = None

    def reset(self, mask: Any = None) -> None:
        """Forget the previous plan of the environments in ``mask`` (all when ``None``)."""
        if mask is None or self.valid is None:
            self.previous, self.valid = None, None
            return
        mask_t = torch.as_tensor(np.asarray(mask, dtype=bool), device=self.valid.device)
        if mask_t.shape != self.valid.shape:
            self.previous, self.valid = None, None  # a different number of envs: start afresh
            return
        self.valid = self.valid & ~mask_t

    def act(self, obs: Any) -> np.ndarray:
        """``(num_envs, action_steps, action_dim)`` actions for a batch of observations."""
        batch = int(np.shape(obs)[0])
        use_previous = (bool(self.sampling["warm_start"]) and self.previous is not None
                        and self.previous.shape[0] == batch)  # a different number of envs starts afresh
        plan = self.planner.plan(obs, generator=self.generator,
                                 previous=self.previous if use_previous else None,
                                 previous_mask=self.valid if use_previous else None, **self.sampling)
        self.previous = plan.trajectory
        self.valid = torch.ones(plan.trajectory.shape[0], dtype=torch.bool, device=plan.trajectory.device)
        self.last_plan = plan
        return plan.actions.cpu().numpy()


def _dims(name: str, dims: Sequence[int] | None, obs_dim: int) -> list[int]:
    out = [int(d) for d in (dims or [])]
    bad = [d for d in out if not 0 <= d < obs_dim]
    if bad or len(set(out)) != len(out):
        raise ValueError(f"{name} must be distinct state columns in [0, {obs_dim}), got {list(dims or [])}")
    return out


class TrajectoryPlanner(OfflineRLPolicy):
    """Base of the diffusion planners; see the module docstring.

    Args (beyond :class:`~dmzoo.algos.offline_rl.OfflineRLPolicy`'s):
        horizon: plan length ``H`` (32; 64 for AntMaze in the paper).
        network / network_params: the denoiser name and its width options.
        diffusion: VP options (``schedule``, ``discrete_steps``, ``prediction``).
        goal_dims: state columns holding the goal (frozen in every row of a plan).
        position_dims: state columns the goal refers to (frozen to the goal in the last row when
            sampling with ``goal_at_end``); same length as ``goal_dims``.
        normalizer: kind of the state and action normalisers (``minmax`` maps to [-1, 1] and
            clips sampled plans to it).
        action_steps: actions executed per plan (1 re-plans at every step).
        ema_decay / ema_every / ema_start: the EMA diffusion model used for planning.
        sampling: default sampling options (see :data:`PLANNER_SAMPLING_DEFAULTS`).
    """

    datamodule = "trajectory"
    weight_averaging = "internal"
    plans_actions: bool = True
    default_network = "Janner_UNet1d"
    default_sampling: dict[str, Any] = dict(PLANNER_SAMPLING_DEFAULTS)

    def __init__(self, obs_dim: int, action_dim: int, horizon: int = 32, network: str | None = None,
                 network_params: Mapping[str, Any] | None = None, diffusion: Mapping[str, Any] | None = None,
                 goal_dims: Sequence[int] | None = None, position_dims: Sequence[int] | None = None,
                 normalizer: str = "minmax", action_steps: int = 1, ema_decay: float = 0.995, ema_every: int = 1,
                 ema_start: int = 1000, discount: float = 0.99, optimizer: Mapping[str, Any] | None = None,
                 sampling: Mapping[str, Any] | None = None, seed: int = 0) -> None:
        super().__init__(obs_dim, action_dim, discount=discount, optimizer=optimizer, sampling=sampling, seed=seed)
        if not isinstance(horizon, int) or isinstance(horizon, bool) or horizon < 2:
            raise ValueError(f"horizon must be an int >= 2, got {horizon!r}")
        if not isinstance(action_steps, int) or not 1 <= action_steps <= horizon - (0 if self.plans_actions else 1):
            raise ValueError(f"action_steps must be an int in [1, {horizon - (0 if self.plans_actions else 1)}] for "
                             f"horizon {horizon}, got {action_steps!r}")
        if ema_every < 1 or ema_start < 0 or not 0.0 <= ema_decay < 1.0:
            raise ValueError(f"need ema_every >= 1, ema_start >= 0 and ema_decay in [0, 1), got {ema_every}, "
                             f"{ema_start}, {ema_decay}")
        self.horizon, self.action_steps = int(horizon), int(action_steps)
        self.network = network or self.default_network
        self.network_params = dict(network_params or {})
        self.diffusion_params = merged_options(PLANNER_DIFFUSION_DEFAULTS, diffusion, "diffusion")
        self.goal_dims = _dims("goal_dims", goal_dims, obs_dim)
        self.position_dims = _dims("position_dims", position_dims, obs_dim)
        if self.position_dims and len(self.position_dims) != len(self.goal_dims):
            raise ValueError(f"position_dims {self.position_dims} must pair with goal_dims {self.goal_dims}")
        if set(self.goal_dims) & set(self.position_dims):
            raise ValueError(f"goal_dims {self.goal_dims} and position_dims {self.position_dims} overlap")
        self.normalizer_kind = normalizer
        self.ema_decay, self.ema_every, self.ema_start = float(ema_decay), int(ema_every), int(ema_start)
        self._check_sampling(self.sampling_defaults)
        self.obs_normalizer = make_normalizer(normalizer, feature_shape=obs_dim)
        self.action_normalizer = make_normalizer(normalizer, feature_shape=action_dim)
        # value statistics of the training segments (Diffuser standardises its value target, DD
        # conditions on the min-max normalised return)
        for name, init in (("value_mean", 0.0), ("value_std", 1.0), ("value_min", 0.0), ("value_max", 1.0)):
            self.register_buffer(name, torch.tensor(init, dtype=torch.float32))
        self.register_buffer("train_mask", self.fix_mask(goal_at_end=False), persistent=False)  # from the config
        self.model: VPDiffusion | None = None
        self.model_ema: VPDiffusion | None = None

    # ------------------------------------------------------------------ construction helpers
    @property
    def row_dim(self) -> int:
        """Numbers per plan row: state (+ action)."""
        return self.obs_dim + (self.action_dim if self.plans_actions else 0)

    def set_diffusion(self, denoiser: nn.Module, condition_encoder: nn.Module | None = None) -> None:
        """Build the VP diffusion over plans (and its frozen EMA copy) from a denoiser; call once."""
        p = self.diffusion_params
        clip = 1.0 if self.normalizer_kind == "minmax" else None
        self.model = VPDiffusion(denoiser, condition_encoder, schedule=p["schedule"],
                                 discrete_steps=p["discrete_steps"], prediction=p["prediction"],
                                 x_min=-clip if clip else None, x_max=clip)
        self.model_ema = frozen_copy(self.model)

    def config_params(self) -> dict[str, Any]:
        """Plain-YAML constructor arguments (what an export's ``config.yaml`` stores)."""
        return {**super().config_params(), "horizon": self.horizon, "network": self.network,
                "network_params": copy.deepcopy(self.network_params), "diffusion": dict(self.diffusion_params),
                "goal_dims": list(self.goal_dims), "position_dims": list(self.position_dims),
                "normalizer": self.normalizer_kind, "action_steps": self.action_steps,
                "ema_decay": self.ema_decay, "ema_every": self.ema_every, "ema_start": self.ema_start}

    def fit_normalizers(self, datamodule: Any) -> None:
        """Fit state / action normalisers on the training rows and the value statistics on the
        training segments (their discounted return-to-go from the first step)."""
        obs = np.asarray(datamodule.training_rows("obs"), dtype=np.float64)
        act = np.asarray(datamodule.training_rows("action"), dtype=np.float64)
        for rows, norm, dim, key in ((obs, self.obs_normalizer, self.obs_dim, "obs"),
                                     (act, self.action_normalizer, self.action_dim, "action")):
            if int(np.prod(rows.shape[1:])) != dim:
                raise ValueError(f"batch key {key!r} has per-step shape {rows.shape[1:]}, but the planner was built "
                                 f"for {dim} numbers per step")
            norm.fit(rows.reshape(-1, dim))
        dataset = getattr(datamodule, "train_dataset", None)
        if dataset is not None and getattr(dataset, "has_returns", False):
            values = segment_values(dataset)
            stats = (values.mean(), max(values.std(), 1e-6), values.min(), values.max())
            for buf, v in zip((self.value_mean, self.value_std, self.value_min, self.value_max), stats):
                buf.fill_(float(v))

    # ------------------------------------------------------------------ layout
    def fix_mask(self, goal_at_end: bool = False) -> torch.Tensor:
        """``(H, row_dim)`` bool: first-row state, goal columns everywhere, optionally the end goal."""
        mask = torch.zeros(self.horizon, self.row_dim, dtype=torch.bool)
        mask[0, : self.obs_dim] = True
        if self.goal_dims:
            mask[:, self.goal_dims] = True
        if goal_at_end:
            if not self.position_dims:
                raise ValueError("goal_at_end needs position_dims (and goal_dims) set on the planner")
            mask[-1, self.position_dims] = True
        return mask

    def normalize_plan(self, obs: torch.Tensor, action: torch.Tensor | None = None) -> torch.Tensor:
        """Environment-unit states ``(B, H, obs_dim)`` (+ actions) -> normalised plan rows."""
        parts = [self.obs_normalizer.normalize(obs.float())]
        if self.plans_actions:
            if action is None:
                raise ValueError(f"{type(self).__name__} plans [state, action] rows and needs actions")
            parts.append(self.action_normalizer.normalize(action.float()))
        return torch.cat(parts, dim=-1)

    def split_plan(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Normalised plan -> (states, actions or None) in environment units."""
        states = self.obs_normalizer.unnormalize(x[..., : self.obs_dim])
        actions = self.action_normalizer.unnormalize(x[..., self.obs_dim:]) if self.plans_actions else None
        return states, actions

    def make_prior(self, obs_n: torch.Tensor, goal_at_end: bool = False) -> torch.Tensor:
        """Zeros with the frozen entries filled from normalised observations ``(B, obs_dim)``."""
        b = obs_n.shape[0]
        prior = torch.zeros(b, self.horizon, self.row_dim, device=obs_n.device, dtype=obs_n.dtype)
        prior[:, 0, : self.obs_dim] = obs_n
        if self.goal_dims:
            prior[:, :, self.goal_dims] = obs_n[:, None, self.goal_dims]
        if goal_at_end:
            # the goal, normalised as a position: place it in the position columns of a raw row
            raw = self.obs_normalizer.unnormalize(obs_n)
            raw[:, self.position_dims] = raw[:, self.goal_dims]
            prior[:, -1, self.position_dims] = self.obs_normalizer.normalize(raw)[:, self.position_dims]
        return prior

    def shift_plan(self, plan: torch.Tensor) -> torch.Tensor:
        """The previous plan advanced by the executed ``action_steps`` rows (last row repeated)."""
        k = self.action_steps
        return torch.cat([plan[:, k:], plan[:, -1:].expand(-1, k, -1)], dim=1)

    # ------------------------------------------------------------------ hooks for subclasses
    def loss_weight(self) -> torch.Tensor | None:
        """Per-entry diffusion loss weight ``(H, row_dim)`` (``None``: uniform)."""
        return None

    def training_condition(self, batch: Mapping[str, torch.Tensor]) -> torch.Tensor | None:
        """The diffusion model's raw condition for a training batch (``None``: unconditional)."""
        return None

    def sampling_condition(self, obs_n: torch.Tensor, opts: Mapping[str, Any]) -> torch.Tensor | None:
        """The raw condition for sampling, one row per plan (``None``: unconditional)."""
        return None

    def guidance(self, opts: Mapping[str, Any]) -> Guidance | None:
        """Guidance of the sampler (classifier and / or classifier-free weights)."""
        return None

    def score_candidates(self, plans: torch.Tensor, opts: Mapping[str, Any]) -> torch.Tensor | None:
        """Ranking score ``(B*N,)`` of clean normalised plans; ``None`` keeps the first candidate."""
        return None

    def plan_actions(self, plan: torch.Tensor) -> torch.Tensor:
        """The first ``action_steps`` actions ``(B, k, action_dim)`` of chosen normalised plans."""
        k = self.action_steps
        if not self.plans_actions:
            raise NotImplementedError(f"{type(self).__name__} plans states only and must recover actions itself")
        return self.action_normalizer.unnormalize(plan[:, :k, self.obs_dim:])

    def head_groups(self) -> dict[str, Iterable[nn.Parameter]]:
        """Optimizer groups of the subclass's heads (value classifier, inverse dynamics, ...)."""
        return {}

    def update_heads(self, batch: Mapping[str, torch.Tensor], x0: torch.Tensor, generator: torch.Generator,
                     optimizers: Mapping[str, Any]) -> dict[str, torch.Tensor]:
        """One gradient step of the heads on the batch (``x0``: its normalised plans); returns logs."""
        return {}

    # ------------------------------------------------------------------ training
    def optimizer_groups(self) -> dict[str, Iterable[nn.Parameter]]:
        if self.model is None:
            raise RuntimeError(f"{type(self).__name__} did not call set_diffusion() in its constructor")
        return {"diffusion": list(self.model.parameters()), **self.head_groups()}

    def batch_plans(self, batch: Mapping[str, torch.Tensor]) -> torch.Tensor:
        """Normalised plans of a trajectory batch (``obs`` / ``action`` of shape ``(B, H, dim)``)."""
        obs = batch["obs"]
        if obs.dim() != 3 or obs.shape[1:] != (self.horizon, self.obs_dim):
            raise ValueError(f"batch obs must be (batch, {self.horizon}, {self.obs_dim}), got {tuple(obs.shape)}")
        return self.normalize_plan(obs, batch.get("action") if self.plans_actions else None)

    def noisy(self, x0: torch.Tensor, generator: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
        """``(x_t, t_in)``: plans noised to random levels of the diffusion model (frozen entries kept
        clean), for training heads on noisy plans. Discrete models include level 0 (clean plans),
        so a head can also score finished plans."""
        assert self.model is not None
        xt, t_in, _ = self.model.noised(x0, generator, min_level=0)
        return torch.where(self.train_mask, x0, xt), t_in

    def clean_time(self, batch: int) -> torch.Tensor:
        """The network time input of a clean plan (level 0, or ``t_min`` in continuous time)."""
        assert self.model is not None
        t = 0.0 if self.model.discrete else float(self.model.schedule.t_min)
        return torch.full((batch,), t, device=self.device)

    def update(self, batch: Mapping[str, torch.Tensor], generator: torch.Generator) -> dict[str, torch.Tensor]:
        opt, groups = self.optimizer_by_name(), self.optimizer_groups()
        x0 = self.batch_plans(batch)
        weight = self.loss_weight()
        loss = self.model.loss(x0, condition=self.training_condition(batch), fix_mask=self.train_mask,
                               loss_weight=None if weight is None else weight.to(x0.device), generator=generator)
        self.step_optimizer(opt["diffusion"], loss, groups["diffusion"])
        logs = {"diffusion_loss": loss.detach()}
        logs.update(self.update_heads(batch, x0, generator, opt))
        self.update_slow_copies()
        return logs

    def update_slow_copies(self) -> None:
        """The EMA diffusion model every ``ema_every`` iterations (a plain copy before ``ema_start``)."""
        n = int(self.updates) + 1
        if n % self.ema_every == 0:
            polyak_update(self.model_ema, self.model, 1.0 if n < self.ema_start else 1.0 - self.ema_decay)

    # ------------------------------------------------------------------ planning
    def _check_sampling(self, opts: Mapping[str, Any]) -> None:
        if int(opts["candidates"]) < 1:
            raise ValueError(f"candidates must be >= 1, got {opts['candidates']}")
        if not 0.0 < float(opts["warm_start_level"]) <= 1.0:
            raise ValueError(f"warm_start_level must be in (0, 1], got {opts['warm_start_level']}")
        if int(opts["warm_start_steps"]) < 1:
            raise ValueError(f"warm_start_steps must be >= 1, got {opts['warm_start_steps']}")
        if bool(opts["goal_at_end"]) and not self.position_dims:
            raise ValueError("goal_at_end=True needs the planner's goal_dims and position_dims")

    def _as_obs(self, obs: Any) -> torch.Tensor:
        x = torch.as_tensor(np.asarray(obs) if not torch.is_tensor(obs) else obs, device=self.device).float()
        if x.dim() == 3 and x.shape[1] == 1:  # an observation history of one step
            x = x[:, 0]
        return super()._as_obs(x)

    def _sample(self, obs_n: torch.Tensor, opts: Mapping[str, Any], warm: torch.Tensor | None,
                generator: torch.Generator | None) -> tuple[torch.Tensor, int]:
        """``(B*N, H, row_dim)`` normalised plans (candidates of one row adjacent), and the network calls."""
        n = int(opts["candidates"])
        rep = obs_n.repeat_interleave(n, dim=0)
        goal_at_end = bool(opts["goal_at_end"])
        prior = self.make_prior(rep, goal_at_end)
        mask = (self.train_mask if not goal_at_end else self.fix_mask(True)).to(prior.device)
        steps, warm_start = int(opts["steps"]), None
        if warm is not None:
            warm_start = WarmStart(self.shift_plan(warm).repeat_interleave(n, dim=0), float(opts["warm_start_level"]))
            steps = int(opts["warm_start_steps"])
        out = self.model_ema.sample(prior, solver=str(opts["solver"]), steps=steps,
                                    condition=self.sampling_condition(rep, opts), fix_mask=mask,
                                    guidance=self.guidance(opts), temperature=float(opts["temperature"]),
                                    warm_start=warm_start, generator=generator)
        return out.x, out.nfe

    @torch.no_grad()
    def plan(self, obs: Any, generator: torch.Generator | None = None, previous: torch.Tensor | None = None,
             previous_mask: torch.Tensor | None = None, **sampling: Any) -> Plan:
        """Plan for a batch of observations ``(B, obs_dim)``; see :class:`Plan`.

        ``sampling`` overrides the default options (unknown keys are an error). With
        ``warm_start=True`` and ``previous`` (the last chosen plans, normalised ``(B, H, row_dim)``),
        the rows where ``previous_mask`` is true (all when ``None``) start from their shifted
        previous plan; the others, and every row without ``previous``, are sampled from noise.
        """
        if self.model_ema is None:
            raise RuntimeError(f"{type(self).__name__} did not call set_diffusion() in its constructor")
        opts = merged_options(self.sampling_defaults, sampling, "sampling")
        self._check_sampling(opts)
        obs_n = self.obs_normalizer.normalize(self._as_obs(obs))
        b, n = obs_n.shape[0], int(opts["candidates"])
        x = torch.empty(b * n, self.horizon, self.row_dim, device=obs_n.device)
        warm_rows = torch.zeros(b, dtype=torch.bool, device=obs_n.device)
        if bool(opts["warm_start"]) and previous is not None:
            if previous.shape != (b, self.horizon, self.row_dim):
                raise ValueError(f"previous plans must be ({b}, {self.horizon}, {self.row_dim}), "
                                 f"got {tuple(previous.shape)}")
            warm_rows = torch.ones_like(warm_rows) if previous_mask is None else previous_mask.to(obs_n.device).bool()
        nfe = 0
        rows_of = torch.arange(b * n, device=obs_n.device).view(b, n)
        for warm_group in (True, False):  # one sampler call per group (warm-started rows, fresh rows)
            sel = warm_rows if warm_group else ~warm_rows
            if not bool(sel.any()):
                continue
            idx = torch.nonzero(sel)[:, 0]
            xs, calls = self._sample(obs_n[idx], opts, previous[idx].to(obs_n.device) if warm_group else None,
                                     generator)
            x[rows_of[idx].reshape(-1)] = xs
            nfe += calls
        scores = self.score_candidates(x, opts)
        cands = x.view(b, n, self.horizon, self.row_dim)
        if scores is None:
            index = torch.zeros(b, dtype=torch.long, device=x.device)
            scores_bn = None
        else:
            scores_bn = scores.view(b, n)
            index = scores_bn.argmax(dim=1)
        best = pick_rows(cands, index)
        actions = self.plan_actions(best).clamp(-1.0, 1.0)
        states, _ = self.split_plan(best)
        return Plan(actions=actions, trajectory=best, states=states, candidates=cands, scores=scores_bn,
                    index=index, nfe=nfe)

    @torch.no_grad()
    def act(self, obs: Any, generator: torch.Generator | None = None, **sampling: Any) -> torch.Tensor:
        """Actions for a batch of observations: ``(B, action_dim)`` with ``action_steps == 1``, else
        ``(B, action_steps, action_dim)``. ``sampling`` as in :meth:`plan` (without a previous plan a
        warm start has nothing to start from, so every call samples from noise)."""
        actions = self.plan(obs, generator=generator, **sampling).actions
        return actions[:, 0] if self.action_steps == 1 else actions

    def sample_actions(self, obs: torch.Tensor, generator: torch.Generator | None = None,
                       **sampling: Any) -> torch.Tensor:
        return self.plan(obs, generator=generator, **sampling).actions[:, 0]

    def make_agent(self, seed: int = 0, **sampling: Any) -> PlannerAgent:
        """An evaluation agent that keeps per-environment plans for warm starts."""
        return PlannerAgent(self, seed=seed, **sampling)
