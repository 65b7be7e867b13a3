"""Shared base of the imitation policies: a diffusion model over action chunks conditioned on observations.

:class:`ActionChunkPolicy` is a ``LightningModule`` holding

* the observation and action normalisers as submodules (their statistics are buffers, so every
  checkpoint and export is self-contained; :meth:`fit_normalizers` fills them from a DataModule),
* a VP diffusion model (:class:`dmzoo.diffusion.VPDiffusion`) whose denoiser and observation
  encoder come from :func:`dmzoo.algos.networks.build_policy_networks`,
* the closed-loop action-chunking contract of Diffusion Policy: ``obs_steps`` observations in,
  ``horizon`` actions predicted, ``action_steps`` of them executed from index ``obs_steps - 1``.

Training knows nothing of solvers. :meth:`act` samples with any VP solver, step count,
temperature, Diffusion-X steps and guidance weight; :meth:`make_agent` binds such options into an
agent for :func:`dmzoo.envs.evaluate`. Every constructor argument is a plain YAML value and is
returned by :meth:`config_params`, which is what an export's ``config.yaml`` stores.

Training noise comes from a private generator re-seeded from ``(seed, rank, step)`` at every
step, so a resumed run draws exactly the noise an uninterrupted one draws and DDP ranks differ.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping
from typing import Any

import lightning as L
import numpy as np
import torch

from dmzoo.data.normalizers import make_normalizer
from dmzoo.diffusion import Guidance, VPDiffusion

from .networks import build_policy_networks
from .optim import adamw_warmup_cosine
from .options import merged_options

DIFFUSION_DEFAULTS: dict[str, Any] = {"schedule": "cosine", "discrete_steps": 100, "prediction": "noise"}
SAMPLING_DEFAULTS: dict[str, Any] = {"solver": "ddpm", "steps": 5, "temperature": 1.0, "diffusion_x_steps": 0,
                                     "w_cfg": 1.0, "step_schedule": "uniform"}
OPTIMIZER_DEFAULTS: dict[str, Any] = {"lr": 1e-4, "weight_decay": 1e-6, "betas": [0.95, 0.999],
                                      "warmup_steps": 500, "schedule": "cosine", "total_steps": 1_000_000}


class PolicyAgent:
    """An :class:`~dmzoo.envs.agent.Agent` that samples a policy with fixed options and its own generator."""

    def __init__(self, policy: "ActionChunkPolicy", seed: int = 0, **sampling: Any) -> None:
        self.policy = policy
        self.sampling = merged_options(policy.sampling_defaults, sampling, "sampling")
        self.n_obs_steps = policy.obs_steps
        self.n_action_steps = policy.action_steps
        self.seed = int(seed)
        self.generator = torch.Generator(device=policy.device).manual_seed(self.seed)

    def act(self, obs: Any) -> np.ndarray:
        return self.policy.act(obs, generator=self.generator, **self.sampling).cpu().numpy()


class ActionChunkPolicy(L.LightningModule):
    """Observation-conditioned diffusion over action chunks (the base of DiffusionPolicy and DiffusionBC).

    Args:
        obs_dim / action_dim: per-step observation and action sizes (low-dim observation, or the
            low-dim part next to the image for ``obs_type="image"``).
        horizon, obs_steps, action_steps: ``H``, ``To`` and ``Ta``.
        network / network_params: denoiser name and its width options (``x_dim`` etc. are derived).
        obs_encoder: options of the observation encoder (``embed_dim``, ``hidden_dims``, ``dropout``).
        obs_type: ``"low_dim"`` or ``"image"``.
        diffusion: VP options (``schedule``, ``discrete_steps``, ``prediction``).
        sampling: default sampling options of :meth:`act` (``solver``, ``steps``, ``temperature``,
            ``diffusion_x_steps``, ``w_cfg``, ``step_schedule``).
        optimizer: AdamW ``lr``, ``weight_decay``, ``betas`` and the learning-rate schedule
            (``warmup_steps`` of linear warm-up, then ``schedule`` = ``"cosine"`` to zero at
            ``total_steps`` or ``"constant"``).
        normalizer: normaliser kind for observations and actions (``minmax`` maps to [-1, 1]).
        relative_action: observation columns (of the current observation) that the actions are
            learned as offsets from, e.g. ``[0, 1]`` for PushT's agent position: the paper's
            velocity-style control for DiffusionBC. The environment still receives absolute
            actions (``act`` adds the offsets back). ``None``: absolute actions.
        seed: seeds the training noise.
    """

    default_network = "Chi_UNet1d"
    default_sampling: dict[str, Any] = {}
    datamodule = "sequence"  # observation-history / action-chunk windows (dmzoo.train.build_datamodule)

    def __init__(self, obs_dim: int, action_dim: int, horizon: int = 16, obs_steps: int = 2, action_steps: int = 8,
                 network: str | None = None, network_params: Mapping[str, Any] | None = None,
                 obs_encoder: Mapping[str, Any] | None = None, obs_type: str = "low_dim",
                 diffusion: Mapping[str, Any] | None = None, sampling: Mapping[str, Any] | None = None,
                 optimizer: Mapping[str, Any] | None = None, normalizer: str = "minmax",
                 relative_action: list[int] | None = None, seed: int = 0) -> None:
        super().__init__()
        for name, value in (("obs_dim", obs_dim), ("action_dim", action_dim), ("horizon", horizon),
                            ("obs_steps", obs_steps), ("action_steps", action_steps)):
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"{name} must be a positive int, got {value!r}")
        if obs_steps > horizon:
            raise ValueError(f"obs_steps={obs_steps} must not exceed horizon={horizon}")
        if obs_steps - 1 + action_steps > horizon:
            raise ValueError(f"obs_steps - 1 + action_steps = {obs_steps - 1 + action_steps} executed rows do not fit "
                             f"in horizon={horizon}")
        self.obs_dim, self.action_dim = obs_dim, action_dim
        self.horizon, self.obs_steps, self.action_steps = horizon, obs_steps, action_steps
        self.obs_type = obs_type
        self.network = network or self.default_network
        self.network_params = dict(network_params or {})
        self.obs_encoder_params = dict(obs_encoder or {})
        self.diffusion_params = merged_options(DIFFUSION_DEFAULTS, diffusion, "diffusion")
        self.sampling_defaults = merged_options(SAMPLING_DEFAULTS, {**self.default_sampling, **dict(sampling or {})},
                                         "sampling")
        self.optimizer_params = merged_options(OPTIMIZER_DEFAULTS, optimizer, "optimizer")
        self.normalizer_kind = normalizer
        self.relative_action = None if relative_action is None else [int(c) for c in relative_action]
        if self.relative_action is not None:
            if obs_type != "low_dim":
                raise ValueError("relative_action needs low-dim observations (the offsets are taken from obs columns)")
            bad = [c for c in self.relative_action if not 0 <= c < obs_dim]
            if bad or len(self.relative_action) != action_dim:
                raise ValueError(f"relative_action must name {action_dim} observation columns in [0, {obs_dim}), "
                                 f"got {relative_action}")
        self.seed = int(seed)
        self.save_hyperparameters(self.config_params())

        denoiser, encoder = build_policy_networks(
            self.network, self.network_params, action_dim=action_dim, horizon=horizon, obs_dim=obs_dim,
            obs_steps=obs_steps, obs_type=obs_type, obs_encoder_params=self.obs_encoder_params)
        clip = 1.0 if normalizer == "minmax" else None  # normalised actions live in [-1, 1]
        self.model = VPDiffusion(denoiser, encoder, schedule=self.diffusion_params["schedule"],
                                 discrete_steps=self.diffusion_params["discrete_steps"],
                                 prediction=self.diffusion_params["prediction"],
                                 x_min=-clip if clip else None, x_max=clip)
        self.obs_normalizer = make_normalizer(normalizer, feature_shape=obs_dim)
        self.action_normalizer = make_normalizer(normalizer, feature_shape=action_dim)
        self._noise = torch.Generator()

    # ------------------------------------------------------------------ config / data
    def config_params(self) -> dict[str, Any]:
        """Plain-YAML constructor arguments that rebuild this module (stored in ``config.yaml``)."""
        return {
            "obs_dim": self.obs_dim, "action_dim": self.action_dim, "horizon": self.horizon,
            "obs_steps": self.obs_steps, "action_steps": self.action_steps, "network": self.network,
            "network_params": copy.deepcopy(self.network_params), "obs_encoder": copy.deepcopy(self.obs_encoder_params),
            "obs_type": self.obs_type, "diffusion": dict(self.diffusion_params),
            "sampling": dict(self.sampling_defaults), "optimizer": copy.deepcopy(self.optimizer_params),
            "normalizer": self.normalizer_kind, "relative_action": self.relative_action, "seed": self.seed,
        }

    def fit_normalizers(self, datamodule: Any, obs_key: str = "obs", action_key: str = "action") -> None:
        """Fit the normalisers on the DataModule's training rows (copied into this module's buffers)."""
        rows = {}
        for key, norm, dim in ((obs_key, self.obs_normalizer, self.obs_dim),
                               (action_key, self.action_normalizer, self.action_dim)):
            rows[key] = np.asarray(datamodule.training_rows(key), dtype=np.float64)
            if int(np.prod(rows[key].shape[1:])) != dim:
                raise ValueError(f"batch key {key!r} has per-step shape {rows[key].shape[1:]}, but the policy was "
                                 f"built for {dim} numbers per step")
            rows[key] = rows[key].reshape(-1, dim)
        self.obs_normalizer.fit(rows[obs_key])
        if self.relative_action is None:
            self.action_normalizer.fit(rows[action_key])
            return
        # offsets of every action of a window from the window's current observation: shifts from
        # -(To - 1) to H - To (pairs across episode ends only widen the range a little)
        ref = rows[obs_key][:, self.relative_action]
        actions, n = rows[action_key], len(ref)
        offsets = [actions[max(k, 0):n + min(k, 0)] - ref[max(-k, 0):n - max(k, 0)]
                   for k in range(1 - self.obs_steps, self.horizon - self.obs_steps + 1)]
        self.action_normalizer.fit(np.concatenate(offsets))

    # ------------------------------------------------------------------ training
    def _condition(self, obs: Any) -> Any:
        if self.obs_type == "image":
            return {"image": obs["image"], "lowdim": self.obs_normalizer.normalize(obs["lowdim"].float())}
        return self.obs_normalizer.normalize(obs.float())

    def _action_origin(self, obs: Any) -> torch.Tensor | float:
        """What actions are offsets from: the current observation's ``relative_action`` columns, or 0."""
        if self.relative_action is None:
            return 0.0
        return obs[:, self.obs_steps - 1, self.relative_action].float()[:, None, :]

    def compute_loss(self, batch: Mapping[str, Any]) -> torch.Tensor:
        """The denoising loss of a batch ``{"obs": (B, To, ...), "action": (B, H, A)}``."""
        obs = batch["obs"] if "obs" in batch else self._image_obs(batch)
        action = self.action_normalizer.normalize(batch["action"].float() - self._action_origin(obs))
        if action.shape[1:] != (self.horizon, self.action_dim):
            raise ValueError(f"batch actions have shape {tuple(action.shape[1:])}, expected "
                             f"({self.horizon}, {self.action_dim})")
        if self.obs_type == "low_dim":
            obs = obs[:, : self.obs_steps]
        return self.model.loss(action, condition=self._condition(obs), generator=self._step_generator())

    def _image_obs(self, batch: Mapping[str, Any]) -> dict[str, torch.Tensor]:
        """A DataModule batch with flat ``image`` (B, To, H, W, 3) / ``lowdim`` keys as the encoder's dict."""
        if self.obs_type != "image" or "image" not in batch or "lowdim" not in batch:
            raise ValueError(f"batch has keys {sorted(batch)}; expected 'obs', or 'image' and 'lowdim' for an "
                             "image policy")
        image = batch["image"]
        if image.dim() == 5 and image.shape[-1] in (1, 3):  # channels-last store rows -> (B, To, 1 view, C, H, W)
            image = image.permute(0, 1, 4, 2, 3)
        if image.dim() == 5:
            image = image[:, :, None]
        return {"image": image, "lowdim": batch["lowdim"]}

    def _step_generator(self) -> torch.Generator:
        rank = self.trainer.global_rank if self._trainer is not None else 0
        step = self.trainer.global_step if self._trainer is not None else 0
        # a fresh, deterministic stream per (seed, rank, step): resume-exact without saving RNG state
        return self._noise.manual_seed(((self.seed * 1_000_003 + rank) * 1_000_000_007 + step) % (2**63))

    def on_train_start(self) -> None:
        # a resumed run skips on_train_epoch_start for the epoch it resumes in
        self.on_train_epoch_start()

    def on_train_epoch_start(self) -> None:
        # Lightning calls set_epoch on a loader's sampler and on batch_sampler.sampler, not on the
        # batch sampler itself; EpochBatchSampler shuffles by its epoch, so set it here, or a resumed
        # run would replay epoch 0's order instead of the order of the epoch it resumes in.
        loader = self.trainer.train_dataloader
        batch_sampler = getattr(loader, "batch_sampler", None)
        if callable(getattr(batch_sampler, "set_epoch", None)):
            batch_sampler.set_epoch(self.current_epoch)

    def training_step(self, batch: Mapping[str, Any], batch_idx: int) -> torch.Tensor:
        loss = self.compute_loss(batch)
        self.log("train/loss", loss, prog_bar=True, batch_size=batch["action"].shape[0])
        return loss

    def validation_step(self, batch: Mapping[str, Any], batch_idx: int) -> torch.Tensor:
        loss = self.compute_loss(batch)
        self.log("val/loss", loss, prog_bar=True, sync_dist=True, batch_size=batch["action"].shape[0])
        return loss

    def configure_optimizers(self) -> Any:
        return adamw_warmup_cosine(self.parameters(), self.optimizer_params)

    # ------------------------------------------------------------------ inference
    def _as_obs(self, obs: Any) -> Any:
        def tensor(x: Any) -> torch.Tensor:
            return torch.as_tensor(np.asarray(x) if not torch.is_tensor(x) else x, device=self.device)

        if self.obs_type == "image":
            if not isinstance(obs, Mapping) or "image" not in obs:
                raise ValueError("an image policy needs observations {'image': ..., 'lowdim' or 'agent_pos': ...}")
            low = obs.get("lowdim", obs.get("agent_pos"))
            image = tensor(obs["image"])
            if image.dim() == 5:  # (B, To, 3, h, w): one camera view
                image = image[:, :, None]
            return {"image": image, "lowdim": tensor(low).float()}
        x = tensor(obs).float()
        if x.dim() == 2 and self.obs_steps == 1:
            x = x[:, None]
        if x.dim() != 3 or x.shape[1:] != (self.obs_steps, self.obs_dim):
            raise ValueError(f"observations must be (batch, {self.obs_steps}, {self.obs_dim}), got {tuple(x.shape)}")
        return x

    @torch.no_grad()
    def sample_actions(self, obs: Any, *, solver: str | None = None, steps: int | None = None,
                       temperature: float | None = None, diffusion_x_steps: int | None = None,
                       w_cfg: float | None = None, step_schedule: str | None = None,
                       generator: torch.Generator | None = None) -> torch.Tensor:
        """The whole predicted chunk ``(B, horizon, action_dim)`` in environment units."""
        opts = dict(self.sampling_defaults)
        for key, value in (("solver", solver), ("steps", steps), ("temperature", temperature),
                           ("diffusion_x_steps", diffusion_x_steps), ("w_cfg", w_cfg), ("step_schedule", step_schedule)):
            if value is not None:
                opts[key] = value
        obs = self._as_obs(obs)
        batch = (obs["lowdim"] if isinstance(obs, dict) else obs).shape[0]
        prior = torch.zeros(batch, self.horizon, self.action_dim, device=self.device)
        guidance = Guidance(w_cfg=float(opts["w_cfg"])) if float(opts["w_cfg"]) != 1.0 else None
        out = self.model.sample(prior, solver=str(opts["solver"]), steps=int(opts["steps"]),
                                condition=self._condition(obs), guidance=guidance,
                                temperature=float(opts["temperature"]),
                                diffusion_x_steps=int(opts["diffusion_x_steps"]),
                                step_schedule=str(opts["step_schedule"]), generator=generator)
        x = out.x.clamp(-1.0, 1.0) if self.normalizer_kind == "minmax" else out.x
        return self.action_normalizer.unnormalize(x) + self._action_origin(obs)

    def act(self, obs: Any, **sampling: Any) -> torch.Tensor:
        """The ``action_steps`` actions to execute, ``(B, Ta, action_dim)``, for a batch of observation histories.

        ``sampling`` takes ``solver``, ``steps``, ``temperature``, ``diffusion_x_steps``, ``w_cfg``,
        ``step_schedule`` and ``generator``; unset options use the module's defaults.
        """
        chunk = self.sample_actions(obs, **sampling)
        start = self.obs_steps - 1
        return chunk[:, start:start + self.action_steps]

    def make_agent(self, seed: int = 0, **sampling: Any) -> PolicyAgent:
        """An evaluation agent with fixed sampling options (see :meth:`act`) and its own seeded generator."""
        return PolicyAgent(self, seed=seed, **sampling)
