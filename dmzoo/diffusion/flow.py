"""Rectified flow (Liu et al. 2023): a straight ODE between data ``x0`` and a source ``x1`` (Gaussian by default).

``x_t = t x1 + (1 - t) x0`` and the network regresses the velocity ``v = x0 - x1``, so sampling
integrates ``x_{t'} = x_t + (t - t') v(x_t, t)`` from ``t = 1`` to 0 with Euler steps. Reflow
retrains on ``(x0, x1)`` pairs that a trained flow produced, which straightens the paths so few
steps suffice. Time is continuous in ``[0, 1]`` or, with ``discrete_steps=T``, the grid ``n / T``.
"""

from __future__ import annotations

import torch
from torch import nn

from .base import DiffusionModel, SampleOutput, SamplingContext, WarmStart, reduce_loss
from .timesteps import _distinct_levels


class RectifiedFlow(DiffusionModel):
    """Rectified flow with an Euler sampler; classifier-free guidance, masks, warm start, Diffusion-X."""

    solvers = ("euler",)
    default_solver, default_steps = "euler", 10
    family = "rectified_flow"
    supports_classifier_guidance = False  # the score conversion is singular at t = 1

    def __init__(self, denoiser: nn.Module, condition_encoder: nn.Module | None = None,
                 discrete_steps: int | None = None, x_min: float | torch.Tensor | None = None,
                 x_max: float | torch.Tensor | None = None) -> None:
        super().__init__(denoiser, condition_encoder)
        if discrete_steps is not None and (not isinstance(discrete_steps, int) or discrete_steps < 1):
            raise ValueError(f"discrete_steps must be a positive int or None, got {discrete_steps!r}")
        self.discrete_steps = discrete_steps
        self.x_min, self.x_max = x_min, x_max

    def loss(self, x0: torch.Tensor, condition: torch.Tensor | None = None, fix_mask: torch.Tensor | None = None,
             loss_weight: torch.Tensor | None = None, noise: torch.Tensor | None = None, reduction: str = "mean",
             generator: torch.Generator | None = None) -> torch.Tensor:
        """``|v(x_t, t) - (x0 - x1)|^2``; ``noise`` is the paired source ``x1`` (reflow), else Gaussian."""
        self.check_training_inputs(x0, fix_mask, loss_weight, noise)
        b = x0.shape[0]
        if self.discrete_steps is None:
            t = torch.rand(b, generator=generator, dtype=x0.dtype)
        else:
            t = torch.randint(1, self.discrete_steps + 1, (b,), generator=generator).to(x0.dtype) / self.discrete_steps
        t = t.to(x0.device)
        x1 = torch.randn(x0.shape, generator=generator, dtype=x0.dtype).to(x0.device) if noise is None else noise
        tt = t.view(-1, *([1] * (x0.dim() - 1)))
        xt = torch.lerp(x0, x1, tt)
        if fix_mask is not None:
            xt = torch.where(fix_mask.bool(), x0, xt)
        v = self.denoiser(xt, t, self.encode_training_condition(condition, b))
        return reduce_loss((v - (x0 - x1)) ** 2, fix_mask, loss_weight, reduction)

    def times(self, steps: int, start: float = 1.0) -> list[float]:
        """``steps + 1`` decreasing times from ``start`` to 0 (grid points ``n / T`` in discrete time)."""
        if self.discrete_steps is None:
            return torch.linspace(start, 0.0, steps + 1, dtype=torch.float64).tolist()
        top = round(start * self.discrete_steps)
        if steps > top:
            raise ValueError(f"a discrete flow with {top} levels to go cannot take {steps} steps; use steps <= {top}")
        levels = _distinct_levels(torch.linspace(top, 1, steps, dtype=torch.float64), top)
        return (levels.to(torch.float64) / self.discrete_steps).tolist() + [0.0]

    def _solve(self, ctx: SamplingContext, solver: str, steps: int, step_schedule: str, z: torch.Tensor,
               warm_start: WarmStart | None, diffusion_x_steps: int) -> SampleOutput:
        """Integrate from the source at ``t = 1`` (``noise``, or a Gaussian draw) to data at ``t = 0``."""
        times = self.times(steps, 1.0 if warm_start is None else warm_start.level)
        x = z if warm_start is None else torch.lerp(warm_start.sample, z, times[0])
        x = ctx.record(ctx.impose(x))
        clip = self.x_min is not None or self.x_max is not None
        t_ins = ctx.times(times[:-1])
        plan = list(range(steps)) + [steps - 1] * diffusion_x_steps  # Diffusion-X repeats the last step
        for k, i in enumerate(plan):
            s, t = times[i], times[i + 1]
            if k >= steps:  # Diffusion-X: place the sample at the last level's signal scale, denoise again
                x, t = x * (1.0 - s), 0.0
            v = ctx.network(x, t_ins[i])
            if clip:  # clip the implied data prediction x0 = x + s v, then recover v
                v = ((x + s * v).clamp(self.x_min, self.x_max) - x) / s
            x = ctx.record(ctx.impose(x.add(v, alpha=s - t)))
        return ctx.result(x, len(plan))

    @torch.no_grad()
    def reflow_pairs(self, prior: torch.Tensor, steps: int = 100, condition: torch.Tensor | None = None,
                     generator: torch.Generator | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """``(x0, x1)`` pairs: Gaussian sources ``x1`` and the data points this flow maps them to."""
        x1 = torch.randn(prior.shape, generator=generator, dtype=prior.dtype).to(prior.device)
        x0 = self.sample(prior, "euler", steps, condition=condition, noise=x1).x
        return x0, x1
