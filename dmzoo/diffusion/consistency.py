"""Consistency models (Song et al. 2023; improved training, Song & Dhariwal 2023).

A consistency function ``f(x; sigma) = c_skip x + c_out F(c_in x; c_noise)`` with
``c_skip(sigma_min) = 1, c_out(sigma_min) = 0`` maps any point of a probability-flow trajectory to
its origin, so one network call samples. Training:

* consistency training (iCT): adjacent levels of a doubling curriculum ``N(k)``, levels drawn from a
  discretised log-normal, weight ``1 / (sigma_{i+1} - sigma_i)``, pseudo-Huber distance, and the
  stop-gradient of the online network as target (iCT's EMA rate 0);
* consistency distillation: the target point comes from one Heun step of a trained EDM teacher.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from .base import DiffusionModel, SampleOutput, SamplingContext, WarmStart
from .edm import EDMDiffusion, karras_sigmas


class ConsistencyModel(DiffusionModel):
    """A consistency model sampled in ``steps`` network calls (1 = one-step generation)."""

    solvers = ("consistency",)
    step_schedules = ("karras",)
    default_solver, default_steps = "consistency", 1
    family = "consistency"
    supports_classifier_guidance = False
    supports_diffusion_x = False  # f is idempotent at sigma_min

    def __init__(self, denoiser: nn.Module, condition_encoder: nn.Module | None = None, sigma_data: float = 0.5,
                 sigma_min: float = 0.002, sigma_max: float = 80.0, rho: float = 7.0, p_mean: float = -1.1,
                 p_std: float = 2.0, s0: int = 10, s1: int = 1280, total_training_steps: int = 100_000,
                 huber_c: float | None = None, x_min: float | torch.Tensor | None = None,
                 x_max: float | torch.Tensor | None = None) -> None:
        super().__init__(denoiser, condition_encoder)
        if not 0 < sigma_min < sigma_max:
            raise ValueError(f"need 0 < sigma_min < sigma_max, got {sigma_min}, {sigma_max}")
        if total_training_steps < 1 or not 1 <= s0 <= s1:
            raise ValueError(f"need total_training_steps >= 1 and 1 <= s0 <= s1, got {total_training_steps}, {s0}, {s1}")
        self.sigma_data, self.sigma_min, self.sigma_max, self.rho = sigma_data, sigma_min, sigma_max, rho
        self.p_mean, self.p_std, self.s0, self.s1 = p_mean, p_std, s0, s1
        self.total_training_steps, self.huber_c = total_training_steps, huber_c
        self.x_min, self.x_max = x_min, x_max
        # the curriculum position lives in the state dict so a resumed run continues it
        self.register_buffer("training_iteration", torch.zeros((), dtype=torch.long))

    def consistency_fn(self, x: torch.Tensor, sigma: torch.Tensor, condition_embedding: torch.Tensor | None = None,
                       x_in: torch.Tensor | None = None) -> torch.Tensor:
        """``f(x; sigma)`` for a per-sample ``sigma`` (batch,)."""
        s = sigma.view(-1, *([1] * (x.dim() - 1)))
        sd2 = self.sigma_data**2
        c_skip = sd2 / ((s - self.sigma_min) ** 2 + sd2)
        c_out = (s - self.sigma_min) * self.sigma_data / (sd2 + s**2).sqrt()
        c_in = 1.0 / (s**2 + sd2).sqrt()
        f = c_skip * x + c_out * self.denoiser(c_in * x, torch.log(sigma) / 4.0, condition_embedding)
        if self.x_min is not None or self.x_max is not None:
            f = f.clamp(self.x_min, self.x_max)
        return f

    def num_scales(self, iteration: int) -> int:
        """iCT's curriculum: ``N(k) = min(s0 2^floor(k / K'), s1) + 1``."""
        k_prime = max(1, math.floor(self.total_training_steps / (math.log2(self.s1 / self.s0) + 1)))
        return min(self.s0 * 2 ** (iteration // k_prime), self.s1) + 1

    def _distance(self, a: torch.Tensor, b: torch.Tensor, fix_mask: torch.Tensor | None,
                  loss_weight: torch.Tensor | None) -> torch.Tensor:
        """Per-sample pseudo-Huber distance ``sqrt(|a - b|^2 + c^2) - c`` over the free entries."""
        sq = (a - b) ** 2
        if loss_weight is not None:
            sq = sq * loss_weight
        if fix_mask is not None:
            sq = sq * (1.0 - fix_mask.to(sq.dtype))
        sq = sq.reshape(sq.shape[0], -1)
        c = self.huber_c if self.huber_c is not None else 0.00054 * math.sqrt(sq.shape[1])
        return torch.sqrt(sq.sum(1) + c * c) - c

    def _levels(self, n: int, device: torch.device, dtype: torch.dtype) -> torch.Tensor:
        return torch.tensor(karras_sigmas(n, self.sigma_min, self.sigma_max, self.rho)[:-1][::-1], device=device,
                            dtype=dtype)  # ascending: sigma_min .. sigma_max

    def loss(self, x0: torch.Tensor, condition: torch.Tensor | None = None, fix_mask: torch.Tensor | None = None,
             loss_weight: torch.Tensor | None = None, noise: torch.Tensor | None = None, reduction: str = "mean",
             generator: torch.Generator | None = None) -> torch.Tensor:
        """Improved consistency training; advances the curriculum by one iteration when training."""
        self.check_training_inputs(x0, fix_mask, loss_weight, noise)
        b = x0.shape[0]
        n = self.num_scales(int(self.training_iteration))
        sig = self._levels(n, x0.device, x0.dtype)
        cdf = torch.erf((torch.log(sig) - self.p_mean) / (math.sqrt(2.0) * self.p_std))
        probs = (cdf[1:] - cdf[:-1]).clamp_min(0).cpu()
        i = torch.multinomial(probs, b, replacement=True, generator=generator).to(x0.device)
        z = torch.randn(x0.shape, generator=generator, dtype=x0.dtype).to(x0.device) if noise is None else noise
        emb = self.encode_training_condition(condition, b)
        lo, hi = sig[i], sig[i + 1]
        view = (-1,) + (1,) * (x0.dim() - 1)
        x_hi, x_lo = x0 + hi.view(view) * z, x0 + lo.view(view) * z
        if fix_mask is not None:
            x_hi, x_lo = torch.where(fix_mask.bool(), x0, x_hi), torch.where(fix_mask.bool(), x0, x_lo)
        with torch.no_grad():
            target = self.consistency_fn(x_lo, lo, emb)
        dist = self._distance(self.consistency_fn(x_hi, hi, emb), target, fix_mask, loss_weight) / (hi - lo)
        if self.training:
            self.training_iteration += 1
        return dist.mean() if reduction == "mean" else dist

    def distillation_loss(self, x0: torch.Tensor, teacher: EDMDiffusion, condition: torch.Tensor | None = None,
                          num_scales: int = 18, fix_mask: torch.Tensor | None = None,
                          loss_weight: torch.Tensor | None = None, target_model: "ConsistencyModel | None" = None,
                          generator: torch.Generator | None = None) -> torch.Tensor:
        """Consistency distillation from an EDM teacher (one Heun step between adjacent levels).

        ``target_model`` gives the target side; pass an EMA copy of this model (Song et al. 2023 use
        rate 0.95 with 18 levels); ``None`` uses the stop-gradient of this model itself.
        """
        target_model = self if target_model is None else target_model
        self.check_training_inputs(x0, fix_mask, loss_weight, None)
        if num_scales < 2:
            raise ValueError(f"num_scales must be >= 2, got {num_scales}")
        b = x0.shape[0]
        sig = self._levels(num_scales, x0.device, x0.dtype)
        i = torch.randint(0, num_scales - 1, (b,), generator=generator).to(x0.device)
        lo, hi = sig[i], sig[i + 1]
        view = (-1,) + (1,) * (x0.dim() - 1)
        z = torch.randn(x0.shape, generator=generator, dtype=x0.dtype).to(x0.device)
        x_hi = x0 + hi.view(view) * z
        if fix_mask is not None:
            x_hi = torch.where(fix_mask.bool(), x0, x_hi)
        emb = self.encode_training_condition(condition, b)
        with torch.no_grad():
            t_emb = None if condition is None else teacher.condition_encoder(condition)
            d1 = (x_hi - teacher.denoise(x_hi, hi, t_emb)) / hi.view(view)
            x_euler = x_hi + (lo - hi).view(view) * d1
            d2 = (x_euler - teacher.denoise(x_euler, lo, t_emb)) / lo.view(view)
            x_lo = x_hi + (lo - hi).view(view) * 0.5 * (d1 + d2)
            if fix_mask is not None:
                x_lo = torch.where(fix_mask.bool(), x0, x_lo)
            target = target_model.consistency_fn(x_lo, lo, emb)
        return self._distance(self.consistency_fn(x_hi, hi, emb), target, fix_mask, loss_weight).mean()

    def _solve(self, ctx: SamplingContext, solver: str, steps: int, step_schedule: str, z: torch.Tensor,
               warm_start: WarmStart | None, diffusion_x_steps: int) -> SampleOutput:
        """Multistep consistency sampling: denoise, re-noise to the next (lower) level, denoise again."""
        start = 1.0 if warm_start is None else warm_start.level
        a, b = self.sigma_max ** (1 / self.rho), self.sigma_min ** (1 / self.rho)
        sigmas = karras_sigmas(steps, self.sigma_min, (b + start * (a - b)) ** self.rho, self.rho)[:-1]
        x = z * sigmas[0] if warm_start is None else warm_start.sample + z * sigmas[0]
        x = ctx.record(ctx.impose(x))
        renoise = ctx.noise(steps - 1) if steps > 1 else None
        t_ins = ctx.times([math.log(s) / 4.0 for s in sigmas])
        for k, sigma in enumerate(sigmas):
            if k > 0:  # re-noise the current estimate to the next level
                scale = math.sqrt(max(sigma**2 - self.sigma_min**2, 0.0)) * ctx.temperature
                x = ctx.impose(x.add(renoise[k - 1], alpha=scale))
            x = ctx.record(ctx.impose(self._f(ctx, x, sigma, t_ins[k])))
        return ctx.result(x, steps)

    def _f(self, ctx: SamplingContext, x: torch.Tensor, sigma: float, t_in: torch.Tensor) -> torch.Tensor:
        sd2 = self.sigma_data**2
        c_skip = sd2 / ((sigma - self.sigma_min) ** 2 + sd2)
        c_out = (sigma - self.sigma_min) * self.sigma_data / math.sqrt(sd2 + sigma**2)
        c_in = 1.0 / math.sqrt(sigma**2 + sd2)
        out = ctx.network(x, t_in, x * c_in)
        f = torch.add(x.mul(c_skip), out, alpha=c_out)
        if self.x_min is not None or self.x_max is not None:
            f = f.clamp(self.x_min, self.x_max)
        return f
