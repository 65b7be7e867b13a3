"""EDM (Karras et al. 2022): preconditioned denoiser, log-normal training noise, rho-spaced Euler/Heun sampling.

``x_sigma = x0 + sigma n`` (no scaling). The network ``F`` is wrapped as
``D(x; sigma) = c_skip x + c_out F(c_in x; c_noise)`` with ``c_noise = ln(sigma) / 4`` as its time input,
and trained with the weight ``lambda(sigma) = (sigma^2 + sigma_data^2) / (sigma sigma_data)^2``.
Sampling integrates ``dx/dsigma = (x - D(x; sigma)) / sigma`` over
``sigma_i = (sigma_max^(1/rho) + i/(N-1) (sigma_min^(1/rho) - sigma_max^(1/rho)))^rho`` and a final 0.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from .base import DiffusionModel, SampleOutput, SamplingContext, WarmStart, reduce_loss


def karras_sigmas(steps: int, sigma_min: float, sigma_max: float, rho: float) -> list[float]:
    """``steps`` noise levels from ``sigma_max`` to ``sigma_min`` spaced in ``sigma^(1/rho)``, then 0."""
    if steps == 1:
        return [sigma_max, 0.0]
    a, b = sigma_max ** (1.0 / rho), sigma_min ** (1.0 / rho)
    return [(a + i / (steps - 1) * (b - a)) ** rho for i in range(steps)] + [0.0]


class EDMDiffusion(DiffusionModel):
    """EDM with ``euler`` (first order) and ``heun`` (second order, ``2 N - 1`` network calls) samplers."""

    solvers = ("euler", "heun")
    step_schedules = ("karras",)
    default_solver, default_steps = "heun", 18
    family = "edm"

    def __init__(self, denoiser: nn.Module, condition_encoder: nn.Module | None = None, sigma_data: float = 0.5,
                 sigma_min: float = 0.002, sigma_max: float = 80.0, rho: float = 7.0, p_mean: float = -1.2,
                 p_std: float = 1.2, x_min: float | torch.Tensor | None = None,
                 x_max: float | torch.Tensor | None = None) -> None:
        super().__init__(denoiser, condition_encoder)
        if not 0 < sigma_min < sigma_max:
            raise ValueError(f"need 0 < sigma_min < sigma_max, got {sigma_min}, {sigma_max}")
        self.sigma_data, self.sigma_min, self.sigma_max, self.rho = sigma_data, sigma_min, sigma_max, rho
        self.p_mean, self.p_std = p_mean, p_std
        self.x_min, self.x_max = x_min, x_max

    # Preconditioning; works for floats and tensors alike.
    def c_skip(self, sigma):
        return self.sigma_data**2 / (sigma**2 + self.sigma_data**2)

    def c_out(self, sigma):
        return sigma * self.sigma_data / (sigma**2 + self.sigma_data**2) ** 0.5

    def c_in(self, sigma):
        return 1.0 / (sigma**2 + self.sigma_data**2) ** 0.5

    @staticmethod
    def c_noise(sigma):
        return torch.log(sigma) / 4.0 if torch.is_tensor(sigma) else math.log(sigma) / 4.0

    def loss_weight_of(self, sigma):
        return (sigma**2 + self.sigma_data**2) / (sigma * self.sigma_data) ** 2

    def denoise(self, x: torch.Tensor, sigma: torch.Tensor, condition_embedding: torch.Tensor | None = None) -> torch.Tensor:
        """``D(x; sigma)`` for a per-sample ``sigma`` of shape (batch,)."""
        s = sigma.view(-1, *([1] * (x.dim() - 1)))
        return self.c_skip(s) * x + self.c_out(s) * self.denoiser(self.c_in(s) * x, self.c_noise(sigma), condition_embedding)

    def loss(self, x0: torch.Tensor, condition: torch.Tensor | None = None, fix_mask: torch.Tensor | None = None,
             loss_weight: torch.Tensor | None = None, noise: torch.Tensor | None = None, reduction: str = "mean",
             generator: torch.Generator | None = None) -> torch.Tensor:
        """``lambda(sigma) |D(x0 + sigma n; sigma) - x0|^2`` with ``ln sigma ~ N(p_mean, p_std^2)``."""
        self.check_training_inputs(x0, fix_mask, loss_weight, noise)
        b = x0.shape[0]
        sigma = torch.exp(self.p_mean + self.p_std * torch.randn(b, generator=generator, dtype=x0.dtype)).to(x0.device)
        n = torch.randn(x0.shape, generator=generator, dtype=x0.dtype).to(x0.device) if noise is None else noise
        s = sigma.view(-1, *([1] * (x0.dim() - 1)))
        x = x0 + s * n
        if fix_mask is not None:
            x = torch.where(fix_mask.bool(), x0, x)
        d = self.denoise(x, sigma, self.encode_training_condition(condition, b))
        return reduce_loss(self.loss_weight_of(s) * (d - x0) ** 2, fix_mask, loss_weight, reduction)

    def sigmas(self, steps: int, start: float = 1.0) -> list[float]:
        """The sampling levels; ``start`` < 1 (warm start) begins part-way along the rho spacing."""
        a, b = self.sigma_max ** (1.0 / self.rho), self.sigma_min ** (1.0 / self.rho)
        top = (b + start * (a - b)) ** self.rho
        return karras_sigmas(steps, self.sigma_min, top, self.rho)

    def _solve(self, ctx: SamplingContext, solver: str, steps: int, step_schedule: str, z: torch.Tensor,
               warm_start: WarmStart | None, diffusion_x_steps: int) -> SampleOutput:
        """Integrate the probability-flow ODE from ``sigma_max`` (or a warm start) to 0."""
        sigmas = self.sigmas(steps, 1.0 if warm_start is None else warm_start.level)
        x = z * sigmas[0] if warm_start is None else warm_start.sample + z * sigmas[0]
        x = ctx.record(ctx.impose(x))
        plan = list(range(steps)) + [steps - 1] * diffusion_x_steps  # Diffusion-X repeats the last step
        nfe = 0
        t_ins = ctx.times([self.c_noise(s) for s in sigmas[:-1]])
        plain = ctx.classifier is None and self.x_min is None and self.x_max is None
        for k, i in enumerate(plan):
            s, t = sigmas[i], sigmas[i + 1]
            nfe += 1
            if plain and (solver == "euler" or t == 0.0 or k >= steps):
                # Euler with D = c_skip x + c_out F folded into two coefficients
                w = 1.0 - t / s
                out = ctx.network(x, t_ins[i], x * self.c_in(s))
                x = ctx.record(ctx.impose(torch.add(x.mul(1.0 - w + w * self.c_skip(s)), out,
                                                    alpha=w * self.c_out(s))))
                continue
            d = self._d(ctx, x, s, t_ins[i])
            x_next = torch.lerp(x, d, 1.0 - t / s)  # Euler: x + (t - s) (x - D) / s
            if solver == "heun" and t > 0.0 and k < steps:
                d_next = self._d(ctx, ctx.impose(x_next), t, t_ins[i + 1])
                nfe += 1
                # trapezoid on the slopes (x - D)/sigma at s and t
                slope = (x - d) / s + (x_next - d_next) / t
                x_next = x + (0.5 * (t - s)) * slope
            x = ctx.record(ctx.impose(x_next))
        return ctx.result(x, nfe, self.c_noise(sigmas[-2]))

    def _d(self, ctx: SamplingContext, x: torch.Tensor, sigma: float, t_in: torch.Tensor) -> torch.Tensor:
        """Guided, clipped ``D(x; sigma)`` at a scalar sigma."""
        out = ctx.network(x, t_in, x * self.c_in(sigma))
        d = torch.add(x.mul(self.c_skip(sigma)), out, alpha=self.c_out(sigma))
        if ctx.classifier is not None and ctx.w_cg != 0.0:
            d = d + ctx.classifier_grad(x, t_in) * sigma**2  # D = x + sigma^2 score
        if self.x_min is not None or self.x_max is not None:
            d = d.clamp(self.x_min, self.x_max)
        return d
