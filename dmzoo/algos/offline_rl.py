"""Shared base of the offline-RL policies (BC, DQL, EDP, IDQL): transitions in, one action per state out.

:class:`OfflineRLPolicy` is a manually optimised ``LightningModule``. What it settles once for
every algorithm:

* **Normalisation.** Observations are standardised by a Gaussian normaliser whose statistics are
  buffers (checkpoints and exports are self-contained); actions stay in the environment's
  ``[-1, 1]`` box (MuJoCo locomotion), and sampled actions are clipped to it.
* **Counting.** ``global_step`` counts every optimizer step, so with a critic and an actor it
  grows twice per batch. The ``updates`` buffer counts gradient *iterations* (batches); EMA
  warm-up, delayed actor updates and noise seeds use it, and it is saved with the weights, so a
  resumed run continues exactly.
* **Randomness.** Each iteration draws its noise from a generator re-seeded from
  ``(seed, rank, updates)`` and runs with the global RNG forked and seeded the same way (dropout),
  so a resumed run draws the same numbers as an uninterrupted one and DDP ranks differ.
* **DDP.** Lightning wraps the module in ``DistributedDataParallel``; every loss goes through
  :meth:`manual_backward` (which all-reduces the gradients), optimizers are built from explicit
  sub-modules, and EMA / target copies are frozen (``requires_grad_(False)``) and updated by
  every rank from identical weights, so they stay identical without communication. Several
  backward passes per batch touch different parameters, so the trainer must use
  ``DDPStrategy(find_unused_parameters=True)`` (see :func:`ddp_strategy`).

Subclasses implement :meth:`update` (one gradient iteration on a batch, returning the numbers to
log) and :meth:`sample_actions`.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Iterable, Mapping
from typing import Any

import lightning as L
import numpy as np
import torch
from torch import nn

from dmzoo.data.normalizers import make_normalizer
from dmzoo.diffusion import VPDiffusion
from dmzoo.nn import build_denoiser
from dmzoo.nn.base import IdentityCondition

from .options import merged_options

OPTIMIZER_DEFAULTS: dict[str, Any] = {"lr": 3e-4, "weight_decay": 0.0, "schedule": "cosine",
                                      "total_steps": 2_000_000, "grad_norm": 0.0}
CRITIC_DEFAULTS: dict[str, Any] = {"hidden_dim": 256, "n_layers": 2, "act": "mish", "layer_norm": False}
DIFFUSION_DEFAULTS: dict[str, Any] = {"schedule": "linear", "discrete_steps": 5, "prediction": "noise"}


def frozen_copy(module: nn.Module) -> nn.Module:
    """A deep copy that takes no gradients (an EMA or target network)."""
    return copy.deepcopy(module).requires_grad_(False)


@torch.no_grad()
def polyak_update(target: nn.Module, online: nn.Module, tau: float) -> None:
    """``target <- tau * online + (1 - tau) * target`` over parameters (buffers are copied).

    One fused ``foreach`` call over all tensors: per-tensor ``lerp_`` calls cost about as much as a
    small network's backward pass when the EMA runs every iteration (IDQL's LNResnet).
    """
    targets, onlines = list(target.parameters()), list(online.parameters())
    if len(targets) != len(onlines):
        raise ValueError(f"target has {len(targets)} parameters, online {len(onlines)}: not copies of one network")
    torch._foreach_lerp_(targets, onlines, float(tau))
    for b_t, b in zip(target.buffers(), online.buffers()):
        b_t.copy_(b)


def expectile_loss(diff: torch.Tensor, tau: float) -> torch.Tensor:
    """IQL's asymmetric square ``|tau - 1(diff < 0)| diff^2`` (mean); ``tau > 0.5`` fits an upper expectile."""
    weight = torch.where(diff < 0, 1.0 - tau, tau)
    return (weight * diff.pow(2)).mean()


def ddp_strategy(start_method: str = "popen") -> Any:
    """The DDP strategy these modules need: several backward passes per batch over different parameters.

    ``start_method`` is Lightning's: ``"popen"`` (re-launch the script, plain ``ddp``), ``"spawn"``, ``"fork"``.
    """
    from lightning.pytorch.strategies import DDPStrategy

    return DDPStrategy(find_unused_parameters=True, start_method=start_method,
                       process_group_backend="gloo" if not torch.cuda.is_available() else None)


def build_action_diffusion(network: str, network_params: Mapping[str, Any], obs_dim: int, action_dim: int,
                           diffusion: Mapping[str, Any]) -> VPDiffusion:
    """A VP diffusion over one action, conditioned on the (normalised) observation itself."""
    denoiser = build_denoiser(network, x_dim=action_dim, cond_dim=obs_dim, **dict(network_params))
    return VPDiffusion(denoiser, IdentityCondition(obs_dim), schedule=diffusion["schedule"],
                       discrete_steps=diffusion["discrete_steps"], prediction=diffusion["prediction"],
                       x_min=-1.0, x_max=1.0)


class OfflineRLAgent:
    """An :class:`~dmzoo.envs.agent.Agent`: a policy sampled with fixed options and its own generator."""

    def __init__(self, policy: "OfflineRLPolicy", seed: int = 0, **sampling: Any) -> None:
        self.policy = policy
        self.sampling = merged_options(policy.sampling_defaults, sampling, "sampling")
        self.generator = torch.Generator(device=policy.device).manual_seed(int(seed))

    def act(self, obs: Any) -> np.ndarray:
        return self.policy.act(obs, generator=self.generator, **self.sampling).cpu().numpy()


class OfflineRLPolicy(L.LightningModule):
    """Base of the transition-based policies; see the module docstring.

    Args:
        obs_dim / action_dim: state and action sizes.
        discount: the TD discount ``gamma``.
        optimizer: ``lr``, ``weight_decay``, ``schedule`` (``"cosine"`` to zero at ``total_steps``
            gradient iterations, or ``"constant"``) and ``grad_norm`` (clip; 0 = off).
        sampling: default options of :meth:`act` (keys depend on the algorithm).
        seed: seeds the training noise.
    """

    default_sampling: dict[str, Any] = {}
    datamodule = "transition"  # what `dmzoo train` feeds it (see dmzoo.train.build_datamodule)
    weight_averaging = "internal"  # EMA / target copies are submodules; no EMA callback

    def __init__(self, obs_dim: int, action_dim: int, discount: float = 0.99,
                 optimizer: Mapping[str, Any] | None = None, sampling: Mapping[str, Any] | None = None,
                 seed: int = 0) -> None:
        super().__init__()
        for name, value in (("obs_dim", obs_dim), ("action_dim", action_dim)):
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"{name} must be a positive int, got {value!r}")
        if not 0.0 <= discount <= 1.0:
            raise ValueError(f"discount must be in [0, 1], got {discount}")
        self.automatic_optimization = False
        self.obs_dim, self.action_dim, self.discount = obs_dim, action_dim, float(discount)
        self.optimizer_params = merged_options(OPTIMIZER_DEFAULTS, optimizer, "optimizer")
        if self.optimizer_params["schedule"] not in ("cosine", "constant"):
            raise ValueError(f"optimizer.schedule must be 'cosine' or 'constant', got "
                             f"{self.optimizer_params['schedule']!r}")
        self.sampling_defaults = merged_options(self.default_sampling, sampling, "sampling")
        self.seed = int(seed)
        self.obs_normalizer = make_normalizer("gaussian", feature_shape=obs_dim)
        self.register_buffer("updates", torch.zeros((), dtype=torch.long))
        self._noise = torch.Generator()

    # ------------------------------------------------------------------ config / data
    def config_params(self) -> dict[str, Any]:
        """Plain-YAML constructor arguments (what an export's ``config.yaml`` stores)."""
        return {"obs_dim": self.obs_dim, "action_dim": self.action_dim, "discount": self.discount,
                "optimizer": dict(self.optimizer_params), "sampling": dict(self.sampling_defaults),
                "seed": self.seed}

    def fit_normalizers(self, datamodule: Any) -> None:
        """Fit the observation normaliser on the DataModule's training rows."""
        rows = np.asarray(datamodule.training_rows("obs"), dtype=np.float64).reshape(-1, self.obs_dim)
        self.obs_normalizer.fit(rows)

    def normalize_obs(self, obs: torch.Tensor) -> torch.Tensor:
        return self.obs_normalizer.normalize(obs.float())

    # ------------------------------------------------------------------ optimisation helpers
    def optimizer_groups(self) -> dict[str, Iterable[nn.Parameter]]:
        """Name -> parameters of each optimizer (in the order :meth:`update` unpacks them)."""
        raise NotImplementedError

    def configure_optimizers(self) -> Any:
        p = self.optimizer_params
        total = max(int(p["total_steps"]), 1)
        optimizers, schedulers = [], []
        for params in self.optimizer_groups().values():
            opt = torch.optim.Adam(list(params), lr=float(p["lr"]), weight_decay=float(p["weight_decay"]))
            optimizers.append(opt)
            if p["schedule"] == "cosine":
                # stepped once per gradient iteration by :meth:`training_step`, not per optimizer step
                schedulers.append(torch.optim.lr_scheduler.LambdaLR(
                    opt, lambda n: 0.5 * (1.0 + math.cos(math.pi * min(n / total, 1.0)))))
        return optimizers, schedulers

    def optimizer_by_name(self) -> dict[str, Any]:
        if self._trainer is None:  # a plain loop (benchmarks): optimizers built once by configure_optimizers
            if "_standalone_optimizers" not in self.__dict__:
                self.__dict__["_standalone_optimizers"] = self.configure_optimizers()[0]
            return dict(zip(self.optimizer_groups(), self.__dict__["_standalone_optimizers"]))
        opts = self.optimizers()
        opts = opts if isinstance(opts, list) else [opts]
        return dict(zip(self.optimizer_groups(), opts))

    def step_optimizer(self, optimizer: Any, loss: torch.Tensor, params: Iterable[nn.Parameter]) -> None:
        """Zero, back-propagate (all-reduced under DDP), clip if configured, step."""
        optimizer.zero_grad(set_to_none=True)
        if self._trainer is None:
            loss.backward()
        else:
            self.manual_backward(loss)
        clip = float(self.optimizer_params["grad_norm"])
        if clip > 0:
            torch.nn.utils.clip_grad_norm_(list(params), clip)
        optimizer.step()

    def step_generator(self) -> torch.Generator:
        """The noise stream of this iteration (see the module docstring)."""
        rank = self.trainer.global_rank if self._trainer is not None else 0
        return self._noise.manual_seed(self._step_seed(rank))

    def _step_seed(self, rank: int) -> int:
        return ((self.seed * 1_000_003 + rank) * 1_000_000_007 + int(self.updates)) % (2**63)

    def randn(self, *shape: int, generator: torch.Generator) -> torch.Tensor:
        return torch.randn(*shape, generator=generator).to(self.device)

    # ------------------------------------------------------------------ training
    def update(self, batch: Mapping[str, torch.Tensor], generator: torch.Generator) -> dict[str, torch.Tensor]:
        """One gradient iteration; returns scalars to log."""
        raise NotImplementedError

    def update_slow_copies(self) -> None:
        """Move the EMA / target copies after an iteration (algorithms that have them override this)."""

    def training_step(self, batch: Mapping[str, torch.Tensor], batch_idx: int) -> None:
        generator = self.step_generator()
        rank = self.trainer.global_rank if self._trainer is not None else 0
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(self._step_seed(rank))  # dropout: resume-exact, different per rank
            logs = self.update(batch, generator)
        self.updates += 1
        schedulers = self.lr_schedulers()
        for sched in (schedulers if isinstance(schedulers, list) else [schedulers] if schedulers else []):
            sched.step()
        batch_size = int(batch["obs"].shape[0])
        for key, value in logs.items():
            self.log(f"train/{key}", value, prog_bar=key.endswith("loss"), batch_size=batch_size)

    # ------------------------------------------------------------------ inference
    def sample_actions(self, obs: torch.Tensor, generator: torch.Generator | None = None,
                       **sampling: Any) -> torch.Tensor:
        """Actions ``(B, action_dim)`` for raw observations ``(B, obs_dim)``."""
        raise NotImplementedError

    def _as_obs(self, obs: Any) -> torch.Tensor:
        x = torch.as_tensor(np.asarray(obs) if not torch.is_tensor(obs) else obs, device=self.device).float()
        if x.dim() == 1:
            x = x[None]
        if x.dim() != 2 or x.shape[1] != self.obs_dim:
            raise ValueError(f"observations must be (batch, {self.obs_dim}), got {tuple(x.shape)}")
        return x

    @torch.no_grad()
    def act(self, obs: Any, generator: torch.Generator | None = None, **sampling: Any) -> torch.Tensor:
        """Actions ``(B, action_dim)`` in ``[-1, 1]`` for a batch of observations; ``sampling`` overrides
        the module's default sampling options (unknown keys are an error)."""
        opts = merged_options(self.sampling_defaults, sampling, "sampling")
        return self.sample_actions(self._as_obs(obs), generator=generator, **opts).clamp(-1.0, 1.0)

    def make_agent(self, seed: int = 0, **sampling: Any) -> OfflineRLAgent:
        """An evaluation agent with fixed sampling options and its own seeded generator."""
        return OfflineRLAgent(self, seed=seed, **sampling)

    def export_state_dict(self) -> dict[str, torch.Tensor]:
        """What an export stores (the whole state: EMA and target copies are submodules)."""
        return self.state_dict()
