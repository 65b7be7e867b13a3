"""SynthER (Lu et al. 2023): a diffusion model of single transitions that upsamples an offline dataset.

The model learns the joint distribution of ``x = [s, a, r, s', d]`` (observation, action, reward,
next observation, terminal flag) concatenated into one vector and standardised per dimension by
a Gaussian normaliser whose statistics are buffers (the checkpoint is self-contained). The
denoiser is the residual MLP ``LNResnet``, unconditional; the diffusion is VP in continuous time,
so one checkpoint samples with every VP solver at any step count. The paper's configuration
(CleanDiffuser, table 6) samples with DDIM in 128 steps at temperature 1; ``diffusion.family="edm"``
trains the EDM model of SynthER's own implementation instead (Euler / Heun samplers).

:meth:`SynthER.synthesize` returns transitions in the source's units: the normaliser is undone,
``terminal`` is thresholded to ``{0, 1}``, actions are clipped to the action box and, by default,
the other continuous fields to the range seen in training (a diffusion model's rare outliers
would otherwise land outside what the simulator can produce). :mod:`dmzoo.algos.synthesize`
writes such samples as a new episode store that any transition-based algorithm trains on.

Training uses automatic optimisation and the project's EMA callback (``weight_averaging =
"callback"``); the training noise comes from a generator re-seeded from ``(seed, rank, step)``,
so a resumed run draws the same noise as an uninterrupted one.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Iterator, Mapping, Sequence
from typing import Any

import lightning as L
import numpy as np
import torch

from dmzoo.data.normalizers import make_normalizer
from dmzoo.diffusion import EDMDiffusion, VPDiffusion
from dmzoo.nn import build_denoiser

from .optim import adamw_warmup_cosine
from .options import merged_options
from .registry import register_algorithm

# The order of the fields inside one transition vector.
FIELDS = ("obs", "action", "reward", "next_obs", "terminal")
# Paper scale (SynthER's residual MLP: width 1024, 6 blocks); configs/net/synther_default.yaml
# repeats it and the CPU preset narrows it.
NETWORK_DEFAULTS: dict[str, Any] = {"emb_dim": 128, "hidden_dim": 1024, "n_blocks": 6, "dropout": 0.0,
                                    "time_embedding": "fourier"}
DIFFUSION_DEFAULTS: dict[str, Any] = {"family": "vp", "schedule": "linear", "discrete_steps": None,
                                      "prediction": "noise"}
# SynthER's own implementation uses EDM (Karras et al. 2022); family "edm" selects it (Euler / Heun)
EDM_DEFAULTS: dict[str, Any] = {"family": "edm", "sigma_data": 0.5, "sigma_min": 0.002, "sigma_max": 80.0,
                                "rho": 7.0, "p_mean": -1.2, "p_std": 1.2}
SAMPLING_DEFAULTS: dict[str, Any] = {"solver": "ddim", "steps": 128, "temperature": 1.0, "clip_to_data": True}
OPTIMIZER_DEFAULTS: dict[str, Any] = {"lr": 3e-4, "weight_decay": 0.0, "betas": [0.9, 0.999], "warmup_steps": 0,
                                      "schedule": "cosine", "total_steps": 100_000}


def _bound(value: float | Sequence[float], dim: int, name: str) -> list[float]:
    """An action bound given as one number or one number per action dimension, as a list."""
    values = [float(value)] * dim if isinstance(value, (int, float)) else [float(v) for v in value]
    if len(values) != dim:
        raise ValueError(f"{name} has {len(values)} entries, expected 1 or action_dim={dim}")
    return values


@register_algorithm("synther")
class SynthER(L.LightningModule):
    """Unconditional diffusion over transition vectors; see the module docstring.

    Args:
        obs_dim / action_dim: observation and action sizes of the source dataset.
        network / network_params: the denoiser (``LNResnet``) and its width options (``x_dim`` and
            ``cond_dim`` follow from the shapes).
        diffusion: ``family`` ``"vp"`` (default) with ``schedule``, ``discrete_steps`` (``None``:
            continuous time) and ``prediction``; or ``"edm"`` with ``sigma_data``, ``sigma_min``,
            ``sigma_max``, ``rho``, ``p_mean``, ``p_std`` (then sample with ``solver="heun"``).
        sampling: defaults of :meth:`synthesize`: ``solver``, ``steps``, ``temperature`` and
            ``clip_to_data`` (clip observations and rewards to the training range).
        optimizer: Adam(W) ``lr``, ``weight_decay``, ``betas``, ``warmup_steps`` of linear warm-up,
            then ``schedule`` (``"cosine"`` to zero at ``total_steps`` or ``"constant"``).
        action_low / action_high: the action box (a number or one per dimension).
        terminal_threshold: a synthesised terminal value at or above it becomes ``True``.
        sample_batch_size: default number of transitions drawn per solver call in :meth:`synthesize`.
        seed: seeds the training noise.
    """

    datamodule = "transition"
    weight_averaging = "callback"
    default_network = "LNResnet"

    def __init__(self, obs_dim: int, action_dim: int, network: str | None = None,
                 network_params: Mapping[str, Any] | None = None, diffusion: Mapping[str, Any] | None = None,
                 sampling: Mapping[str, Any] | None = None, optimizer: Mapping[str, Any] | None = None,
                 action_low: float | Sequence[float] = -1.0, action_high: float | Sequence[float] = 1.0,
                 terminal_threshold: float = 0.5, sample_batch_size: int = 8192, seed: int = 0) -> None:
        super().__init__()
        for name, value in (("obs_dim", obs_dim), ("action_dim", action_dim),
                            ("sample_batch_size", sample_batch_size)):
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"{name} must be a positive int, got {value!r}")
        self.obs_dim, self.action_dim = obs_dim, action_dim
        self.network = network or self.default_network
        # the paper's widths fill what is not given (an unknown key is refused by the network itself)
        self.network_params = ({**NETWORK_DEFAULTS, **dict(network_params or {})}
                               if self.network == self.default_network else dict(network_params or {}))
        for reserved in ("x_dim", "cond_dim"):
            if reserved in self.network_params:
                raise ValueError(f"network_params must not set {reserved!r}: it follows from obs_dim and action_dim")
        family = dict(diffusion or {}).get("family", "vp")
        if family not in ("vp", "edm"):
            raise ValueError(f"diffusion.family must be 'vp' or 'edm', got {family!r}")
        self.diffusion_params = merged_options(DIFFUSION_DEFAULTS if family == "vp" else EDM_DEFAULTS, diffusion,
                                               f"diffusion ({family})")
        # EDM has its own samplers: Heun unless told otherwise
        family_sampling = {**SAMPLING_DEFAULTS, "solver": "heun"} if family == "edm" else SAMPLING_DEFAULTS
        self.sampling_defaults = merged_options(family_sampling, sampling, "sampling")
        self.optimizer_params = merged_options(OPTIMIZER_DEFAULTS, optimizer, "optimizer")
        if self.optimizer_params["schedule"] not in ("cosine", "constant"):
            raise ValueError(f"optimizer.schedule must be 'cosine' or 'constant', got "
                             f"{self.optimizer_params['schedule']!r}")
        self.action_low = _bound(action_low, action_dim, "action_low")
        self.action_high = _bound(action_high, action_dim, "action_high")
        if any(lo >= hi for lo, hi in zip(self.action_low, self.action_high)):
            raise ValueError(f"action_low {self.action_low} must be below action_high {self.action_high}")
        self.terminal_threshold = float(terminal_threshold)
        self.sample_batch_size = int(sample_batch_size)
        self.seed = int(seed)
        self.save_hyperparameters(self.config_params())

        dim = self.transition_dim
        denoiser = build_denoiser(self.network, x_dim=dim, cond_dim=0, **self.network_params)
        options = {k: v for k, v in self.diffusion_params.items() if k != "family"}
        self.model = (VPDiffusion if family == "vp" else EDMDiffusion)(denoiser, None, **options)
        self.normalizer = make_normalizer("gaussian", feature_shape=dim)
        # training range of every field (clip_to_data); filled by fit_statistics
        self.register_buffer("data_min", torch.full((dim,), -math.inf))
        self.register_buffer("data_max", torch.full((dim,), math.inf))
        self._noise = torch.Generator()

    # ------------------------------------------------------------------ layout / config
    @property
    def transition_dim(self) -> int:
        """Length of one transition vector: ``2 obs_dim + action_dim + 2``."""
        return 2 * self.obs_dim + self.action_dim + 2

    def layout(self) -> dict[str, slice]:
        """Field name -> its columns in the transition vector (in :data:`FIELDS` order)."""
        sizes = {"obs": self.obs_dim, "action": self.action_dim, "reward": 1, "next_obs": self.obs_dim,
                 "terminal": 1}
        out, start = {}, 0
        for name in FIELDS:
            out[name] = slice(start, start + sizes[name])
            start += sizes[name]
        return out

    def config_params(self) -> dict[str, Any]:
        """Plain-YAML constructor arguments (what an export's ``config.yaml`` stores)."""
        return {"obs_dim": self.obs_dim, "action_dim": self.action_dim, "network": self.network,
                "network_params": copy.deepcopy(self.network_params), "diffusion": dict(self.diffusion_params),
                "sampling": dict(self.sampling_defaults), "optimizer": copy.deepcopy(self.optimizer_params),
                "action_low": list(self.action_low), "action_high": list(self.action_high),
                "terminal_threshold": self.terminal_threshold, "sample_batch_size": self.sample_batch_size,
                "seed": self.seed}

    # ------------------------------------------------------------------ data
    def pack(self, transitions: Mapping[str, Any]) -> torch.Tensor:
        """``(B, transition_dim)`` float tensor from ``obs, action, reward, next_obs, terminal`` arrays."""
        missing = [k for k in FIELDS if k not in transitions]
        if missing:
            raise KeyError(f"transitions lack {missing}; SynthER needs {list(FIELDS)}")
        parts = []
        for name, cols in self.layout().items():
            value = transitions[name]
            t = (value if torch.is_tensor(value) else torch.as_tensor(np.asarray(value))).to(self.device)
            t = t.float().reshape(t.shape[0], -1)
            if t.shape[1] != cols.stop - cols.start:
                raise ValueError(f"transition field {name!r} has {t.shape[1]} numbers per row, expected "
                                 f"{cols.stop - cols.start}")
            parts.append(t)
        rows = {p.shape[0] for p in parts}
        if len(rows) != 1:
            raise ValueError(f"transition fields have different numbers of rows: {sorted(rows)}")
        return torch.cat(parts, dim=1)

    def fit_statistics(self, transitions: Mapping[str, Any]) -> None:
        """Fit the normaliser and the per-dimension training range on a mapping of transition arrays."""
        x = self.pack(transitions).double().cpu()
        self.normalizer.fit(x.numpy())
        self.data_min.copy_(x.min(dim=0).values.float())
        self.data_max.copy_(x.max(dim=0).values.float())

    def fit_normalizers(self, datamodule: Any) -> None:
        """Fit the statistics on every training transition of a ``TransitionDataModule``.

        The rewards must reach the model in the source's units, so that synthetic data can be
        stored next to real data: a DataModule that rescales rewards is refused.
        """
        if getattr(datamodule, "train_dataset", None) is None:
            datamodule.setup("fit")
        scaled = (getattr(datamodule, "reward_normalization", None) is not None
                  or float(getattr(datamodule, "reward_scale", 1.0)) != 1.0
                  or float(getattr(datamodule, "reward_shift", 0.0)) != 0.0)
        if scaled:
            raise ValueError("SynthER learns rewards in the dataset's units; build the TransitionDataModule with "
                             "reward_normalization=None, reward_scale=1 and reward_shift=0")
        dataset = datamodule.train_dataset
        self.fit_statistics(dataset.__getitems__(np.arange(len(dataset))))

    # ------------------------------------------------------------------ training
    def _step_generator(self) -> torch.Generator:
        rank = self.trainer.global_rank if self._trainer is not None else 0
        step = self.trainer.global_step if self._trainer is not None else 0
        # a fresh, deterministic stream per (seed, rank, step): resume-exact without saving RNG state
        return self._noise.manual_seed(((self.seed * 1_000_003 + rank) * 1_000_000_007 + step) % (2**63))

    def compute_loss(self, batch: Mapping[str, Any], generator: torch.Generator | None = None) -> torch.Tensor:
        """The denoising loss of a batch of transitions (normalised inside)."""
        x = self.normalizer.normalize(self.pack(batch))
        return self.model.loss(x, generator=generator if generator is not None else self._step_generator())

    def training_step(self, batch: Mapping[str, Any], batch_idx: int) -> torch.Tensor:
        loss = self.compute_loss(batch)
        self.log("train/loss", loss, prog_bar=True, batch_size=int(batch["obs"].shape[0]))
        return loss

    def validation_step(self, batch: Mapping[str, Any], batch_idx: int) -> torch.Tensor:
        # a fixed noise stream per batch, so validation losses of different checkpoints compare
        loss = self.compute_loss(batch, generator=torch.Generator().manual_seed(batch_idx))
        self.log("val/loss", loss, prog_bar=True, sync_dist=True, batch_size=int(batch["obs"].shape[0]))
        return loss

    def configure_optimizers(self) -> Any:
        return adamw_warmup_cosine(self.parameters(), self.optimizer_params)

    # ------------------------------------------------------------------ synthesis
    @torch.no_grad()
    def sample_normalized(self, n: int, *, solver: str, steps: int, temperature: float,
                          generator: torch.Generator | None = None) -> torch.Tensor:
        """``n`` raw samples of the model in normalised units, ``(n, transition_dim)``."""
        prior = torch.zeros(n, self.transition_dim, device=self.device)
        return self.model.sample(prior, solver=solver, steps=int(steps), temperature=float(temperature),
                                 generator=generator).x

    def to_source_units(self, x: torch.Tensor, clip_to_data: bool = True) -> dict[str, np.ndarray]:
        """Unnormalise samples and split them into fields (terminal thresholded, actions clipped)."""
        x = self.normalizer.unnormalize(x.float())
        if clip_to_data:
            x = torch.maximum(torch.minimum(x, self.data_max.to(x.dtype)), self.data_min.to(x.dtype))
        cols = self.layout()
        low = torch.tensor(self.action_low, device=x.device, dtype=x.dtype)
        high = torch.tensor(self.action_high, device=x.device, dtype=x.dtype)
        out = {
            "obs": x[:, cols["obs"]],
            "action": torch.maximum(torch.minimum(x[:, cols["action"]], high), low),
            "reward": x[:, cols["reward"]].reshape(-1),
            "next_obs": x[:, cols["next_obs"]],
        }
        arrays = {k: v.cpu().numpy().astype(np.float32) for k, v in out.items()}
        arrays["terminal"] = (x[:, cols["terminal"]].reshape(-1) >= self.terminal_threshold).cpu().numpy()
        return arrays

    def iter_synthesize(self, n: int, *, solver: str | None = None, steps: int | None = None,
                        temperature: float | None = None, clip_to_data: bool | None = None,
                        generator: torch.Generator | None = None,
                        batch_size: int | None = None) -> Iterator[dict[str, np.ndarray]]:
        """Yield :meth:`synthesize`'s output in chunks of at most ``batch_size`` transitions (streaming writes)."""
        if not isinstance(n, int) or isinstance(n, bool) or n < 1:
            raise ValueError(f"n must be a positive int, got {n!r}")
        given = {"solver": solver, "steps": steps, "temperature": temperature, "clip_to_data": clip_to_data}
        opts = merged_options(self.sampling_defaults, {k: v for k, v in given.items() if v is not None}, "sampling")
        chunk = self.sample_batch_size if batch_size is None else int(batch_size)
        if chunk < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size!r}")
        was_training = self.training
        self.eval()
        try:
            done = 0
            while done < n:
                b = min(chunk, n - done)
                x = self.sample_normalized(b, solver=str(opts["solver"]), steps=int(opts["steps"]),
                                           temperature=float(opts["temperature"]), generator=generator)
                yield self.to_source_units(x, clip_to_data=bool(opts["clip_to_data"]))
                done += b
        finally:
            self.train(was_training)

    def synthesize(self, n: int, *, solver: str | None = None, steps: int | None = None,
                   temperature: float | None = None, clip_to_data: bool | None = None,
                   generator: torch.Generator | None = None, batch_size: int | None = None,
                   progress: bool = False) -> dict[str, np.ndarray]:
        """``n`` synthetic transitions: ``obs, action, next_obs (n, dim) float32``, ``reward (n,) float32``,
        ``terminal (n,) bool``, in the source's units.

        ``solver`` / ``steps`` / ``temperature`` / ``clip_to_data`` default to the module's sampling
        defaults (DDIM, 128 steps, 1.0, True); ``generator`` makes the draw reproducible;
        ``batch_size`` transitions are sampled per solver call; ``progress`` shows a progress bar.
        """
        chunks = self.iter_synthesize(n, solver=solver, steps=steps, temperature=temperature,
                                      clip_to_data=clip_to_data, generator=generator, batch_size=batch_size)
        parts: list[dict[str, np.ndarray]] = []
        with progress_bar(n, progress) as bar:
            for part in chunks:
                parts.append(part)
                bar.update(part["obs"].shape[0])
        return {k: np.concatenate([p[k] for p in parts]) for k in FIELDS}


class _NoBar:
    def __enter__(self) -> "_NoBar":
        return self

    def __exit__(self, *exc: Any) -> None:
        return None

    def update(self, n: int) -> None:
        return None


def progress_bar(total: int, enabled: bool) -> Any:
    """A tqdm bar over ``total`` transitions, or a no-op stand-in."""
    if not enabled:
        return _NoBar()
    from tqdm.auto import tqdm

    return tqdm(total=total, desc="synthesize", unit="tr", unit_scale=True)
