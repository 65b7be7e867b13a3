"""The variance-preserving diffusion (DDPM / score SDE), in discrete or continuous time, and its solvers.

One trained network (noise or data prediction) samples with every solver here at any step count:

==================  =========================================================  ===========
solver              update (x0-form; ``h = lambda_t - lambda_s``)               network calls
==================  =========================================================  ===========
ddpm                ancestral step, posterior variance ``sigma_t^2 (1-e^-2h)``  1 per step
sde-dpmsolver++1    the same update written as DPM-Solver++ (Lu et al. 2022b)   1 per step
ddim                ``x_t = sigma_t/sigma_s x_s + alpha_t (1 - e^-h) x0``       1 per step
dpmsolver-1         DDIM written in noise form (identical in exact arithmetic)  1 per step
dpmsolver++1        DDIM written in data form (identical in exact arithmetic)   1 per step
dpmsolver-2         single-step 2nd order, midpoint in lambda (noise form)      2 per step
dpmsolver++2m       multistep 2nd order on the data prediction                  1 per step
sde-dpmsolver++2m   multistep 2nd order SDE (midpoint variant)                  1 per step
==================  =========================================================  ===========

Steps into clean data (``sigma_t = 0``, the last step of a discrete-time model) are taken at first
order, because the second-order corrections divide by ``h = inf`` there.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from .base import DiffusionModel, SampleOutput, SamplingContext, WarmStart, reduce_loss
from .schedules import DiscreteSchedule, NoiseSchedule, make_schedule
from .timesteps import STEP_SCHEDULES, continuous_times, discrete_levels

VP_SOLVERS = ("ddpm", "ddim", "dpmsolver-1", "dpmsolver-2", "dpmsolver++1", "dpmsolver++2m",
              "sde-dpmsolver++1", "sde-dpmsolver++2m")
_STOCHASTIC = {"ddpm", "sde-dpmsolver++1", "sde-dpmsolver++2m"}
_FIRST_ORDER = {"ddpm", "ddim", "dpmsolver-1", "dpmsolver++1", "sde-dpmsolver++1"}


class _Point:
    """One point of the solver's time grid: network time, alpha, sigma, lambda (host floats)."""

    __slots__ = ("t", "alpha", "sigma", "lam")

    def __init__(self, t: float, alpha: float, sigma: float) -> None:
        self.t, self.alpha, self.sigma = t, alpha, sigma
        self.lam = math.inf if sigma == 0.0 else math.log(alpha) - math.log(sigma)


class VPDiffusion(DiffusionModel):
    """VP diffusion over a denoiser predicting the noise (``prediction="noise"``) or the data (``"data"``).

    ``discrete_steps=T`` trains on integer levels 1..T (the network sees the level) and samples on
    distinct levels; ``None`` is continuous time in ``[t_min, t_max]`` (the network sees ``t``).
    ``x_min``/``x_max`` clip the data prediction during sampling (bounded actions).
    """

    solvers = VP_SOLVERS
    step_schedules = STEP_SCHEDULES
    default_solver, default_steps = "ddim", 5
    family = "vp"

    def __init__(self, denoiser: nn.Module, condition_encoder: nn.Module | None = None,
                 schedule: str | NoiseSchedule = "linear", discrete_steps: int | None = None,
                 prediction: str = "noise", x_min: float | torch.Tensor | None = None,
                 x_max: float | torch.Tensor | None = None) -> None:
        super().__init__(denoiser, condition_encoder)
        if prediction not in ("noise", "data"):
            raise ValueError(f"prediction must be 'noise' or 'data', got {prediction!r}")
        if discrete_steps is not None and (not isinstance(discrete_steps, int) or discrete_steps < 1):
            raise ValueError(f"discrete_steps must be a positive int or None, got {discrete_steps!r}")
        self.prediction = prediction
        self.schedule = make_schedule(schedule)
        self.discrete = discrete_steps is not None
        self.table = DiscreteSchedule.from_continuous(self.schedule, discrete_steps) if self.discrete else None
        self.x_min, self.x_max = x_min, x_max

    # ------------------------------------------------------------------ noise levels
    def _point_at_level(self, level: int) -> _Point:
        return _Point(float(level), float(self.table.alpha[level]), float(self.table.sigma[level]))

    @staticmethod
    def _point_from_lambda(lam: float, t: float) -> _Point:
        return _Point(t, math.sqrt(1.0 / (1.0 + math.exp(-2.0 * lam))), math.sqrt(1.0 / (1.0 + math.exp(2.0 * lam))))

    def _point_at_time(self, t: float) -> _Point:
        tt = torch.tensor(t, dtype=torch.float64)
        return _Point(t, float(self.schedule.alpha(tt)), float(self.schedule.sigma(tt)))

    def marginal(self, t_in: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(alpha, sigma)`` at the network's time input; fractional discrete levels interpolate lambda."""
        t = t_in.detach().to("cpu", torch.float64)
        if not self.discrete:
            return self.schedule.alpha(t), self.schedule.sigma(t)
        levels = t.round().long().clamp(0, self.table.T)
        alpha, sigma = self.table.alpha[levels], self.table.sigma[levels]
        fractional = t != levels
        if fractional.any():  # only between levels >= 1 (DPM-Solver-2 midpoints), where lambda is finite
            lo = t.floor().long().clamp(1, self.table.T - 1)
            lams = self.table.lambda_
            lam = lams[lo] + (lams[lo + 1] - lams[lo]) * (t - lo)
            alpha = torch.where(fractional, torch.sigmoid(2 * lam).sqrt(), alpha)
            sigma = torch.where(fractional, torch.sigmoid(-2 * lam).sqrt(), sigma)
        return alpha, sigma

    def _midpoint(self, s: _Point, t: _Point) -> _Point:
        """The point halfway between ``s`` and ``t`` in lambda (DPM-Solver-2's intermediate evaluation)."""
        lam = 0.5 * (s.lam + t.lam)
        if self.discrete:
            # fractional level between two integer levels whose lambdas bracket lam (both levels >= 1 here)
            lams = self.table.lambda_
            n = int(torch.searchsorted(-lams[1:], torch.tensor(-lam, dtype=torch.float64))) + 1
            level = n - (lam - float(lams[n])) / (float(lams[n - 1]) - float(lams[n]))
            return self._point_from_lambda(lam, level)
        t_mid = float(self.schedule.inverse_lambda(torch.tensor(lam, dtype=torch.float64)))
        return self._point_from_lambda(lam, t_mid)

    def grid(self, steps: int, step_schedule: str = "uniform", start: float = 1.0) -> list[_Point]:
        """``steps + 1`` points from the noisiest (scaled by ``start`` in [0, 1]) to the cleanest (cached)."""
        cache = self.__dict__.setdefault("_grid_cache", {})
        key = (steps, step_schedule, float(start))
        if key not in cache:
            if len(cache) > 64:
                cache.clear()
            cache[key] = self._make_grid(steps, step_schedule, start)
        return cache[key]

    def midpoints(self, grid: list[_Point]) -> list[_Point | None]:
        """DPM-Solver-2's intermediate point of each step (None for a step into clean data), cached."""
        cache = self.__dict__.setdefault("_midpoint_cache", {})
        key = id(grid)
        if key not in cache or cache[key][0] is not grid:
            if len(cache) > 64:
                cache.clear()
            cache[key] = (grid, [self._midpoint(s, t) if t.sigma > 0.0 else None for s, t in zip(grid[:-1], grid[1:])])
        return cache[key][1]

    def _make_grid(self, steps: int, step_schedule: str, start: float) -> list[_Point]:
        if self.discrete:
            top = max(1, round(start * self.table.T))
            levels = discrete_levels(self.table, steps, step_schedule, level_start=top)
            return [self._point_at_level(n) for n in levels.tolist()]
        s = self.schedule
        t_start = s.t_min + start * (s.t_max - s.t_min)
        return [self._point_at_time(t) for t in continuous_times(s, steps, step_schedule, t_start=t_start).tolist()]

    # ------------------------------------------------------------------ training
    def noised(self, x0: torch.Tensor, generator: torch.Generator | None = None, noise: torch.Tensor | None = None,
               min_level: int = 1) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(x_t, t_in, eps)``: each row of ``x0`` noised to its own random training time.

        Times are drawn as training draws them: a level in ``[min_level, T]`` for a discrete model
        (``min_level=0`` includes clean rows, for heads that also score finished samples), ``t``
        uniform in ``[t_min, t_max]`` in continuous time; ``t_in`` is the network's time input.
        Random numbers come from ``generator`` on the CPU (times first, then ``eps`` unless given).
        """
        b, dev = x0.shape[0], x0.device
        if self.discrete:
            levels = torch.randint(int(min_level), self.table.T + 1, (b,), generator=generator, device="cpu")
            t_in = levels.to(dev, x0.dtype)
            alpha, sigma = self.table.alpha[levels], self.table.sigma[levels]
        else:
            s = self.schedule
            t = s.t_min + (s.t_max - s.t_min) * torch.rand(b, generator=generator, device="cpu", dtype=torch.float64)
            t_in = t.to(dev, x0.dtype)
            alpha, sigma = s.alpha(t), s.sigma(t)
        view = (b,) + (1,) * (x0.dim() - 1)
        alpha, sigma = alpha.to(dev, x0.dtype).view(view), sigma.to(dev, x0.dtype).view(view)
        eps = torch.randn(x0.shape, generator=generator, device="cpu", dtype=x0.dtype).to(dev) if noise is None else noise
        return alpha * x0 + sigma * eps, t_in, eps

    def loss(self, x0: torch.Tensor, condition: torch.Tensor | None = None, fix_mask: torch.Tensor | None = None,
             loss_weight: torch.Tensor | None = None, noise: torch.Tensor | None = None, reduction: str = "mean",
             generator: torch.Generator | None = None) -> torch.Tensor:
        """Denoising score matching: regress the noise (or the data) from ``x_t = alpha x0 + sigma eps``."""
        self.check_training_inputs(x0, fix_mask, loss_weight, noise)
        b = x0.shape[0]
        xt, t_in, eps = self.noised(x0, generator=generator, noise=noise)
        if fix_mask is not None:
            xt = torch.where(fix_mask.bool(), x0, xt)
        out = self.denoiser(xt, t_in, self.encode_training_condition(condition, b, None))
        target = eps if self.prediction == "noise" else x0
        return reduce_loss((out - target) ** 2, fix_mask, loss_weight, reduction)

    # ------------------------------------------------------------------ sampling
    def _x0(self, ctx: SamplingContext, x: torch.Tensor, out: torch.Tensor, p: _Point, t_in: torch.Tensor) -> torch.Tensor:
        """The (guided, clipped) data prediction at grid point ``p``."""
        x0 = out if self.prediction == "data" else torch.add(x, out, alpha=-p.sigma).mul_(1.0 / p.alpha)
        if ctx.classifier is not None and ctx.w_cg != 0.0:
            # eps <- eps - w sigma grad log p  <=>  x0 <- x0 + w sigma^2 / alpha grad log p
            x0 = x0 + ctx.classifier_grad(x, t_in) * (p.sigma**2 / p.alpha)
        if self.x_min is not None or self.x_max is not None:
            x0 = x0.clamp(self.x_min, self.x_max)
        return x0

    def _solve(self, ctx: SamplingContext, solver: str, steps: int, step_schedule: str, z: torch.Tensor,
               warm_start: WarmStart | None, extra: int) -> SampleOutput:
        grid = self.grid(steps, step_schedule, 1.0 if warm_start is None else warm_start.level)
        x = z if warm_start is None else grid[0].alpha * warm_start.sample + grid[0].sigma * z
        x = ctx.record(ctx.impose(x))
        stochastic = solver in _STOCHASTIC
        # Plain first-order solvers fold the x0 conversion into two host-side coefficients per step,
        # so each step costs the network call plus two tensor ops.
        fast = (solver in _FIRST_ORDER and ctx.classifier is None and self.x_min is None and self.x_max is None)
        t_ins = ctx.times([p.t for p in grid[:-1]])
        if solver == "dpmsolver-2":  # midpoints of the steps (none for a step into clean data)
            mids = self.midpoints(grid)
            t_mids = ctx.times([m.t if m is not None else 0.0 for m in mids])
        step_noise = ctx.noise(steps).unbind(0) if stochastic else None  # one draw for all steps
        x0_prev, h_prev, nfe = None, None, 0
        schedule = list(range(steps)) + [steps - 1] * extra  # Diffusion-X repeats the last step
        for k, i in enumerate(schedule):
            s, t = grid[i], grid[i + 1]
            if k >= steps:
                # Diffusion-X: the sample, at the last level's signal scale, is denoised again
                x_in = x * s.alpha
                x = ctx.record(ctx.impose(self._x0(ctx, x_in, ctx.network(x_in, t_ins[i]), s, t_ins[i])))
                nfe += 1
                continue
            eh = 0.0 if t.sigma == 0.0 else math.exp(s.lam - t.lam)  # e^{-h}
            out = ctx.network(x, t_ins[i])
            nfe += 1
            if stochastic:
                a, b, c = t.sigma / s.sigma * eh, t.alpha * (1.0 - eh * eh), t.sigma * math.sqrt(max(0.0, 1.0 - eh * eh))
            else:
                a, b, c = t.sigma / s.sigma, t.alpha * (1.0 - eh), 0.0
            if fast:
                if self.prediction == "noise":  # x0 = (x - sigma eps) / alpha folded into the coefficients
                    a, b = a + b / s.alpha, -b * s.sigma / s.alpha
                x = torch.add(x.mul(a), out, alpha=b)
            else:
                x0 = self._x0(ctx, x, out, s, t_ins[i])
                second_order = solver in ("dpmsolver++2m", "sde-dpmsolver++2m") and x0_prev is not None \
                    and t.sigma > 0.0
                if second_order:
                    r = h_prev / (t.lam - s.lam)
                    # (1 + 1/2r) x0 - 1/2r x0_prev, for the ODE and the (midpoint) SDE variant alike
                    d = torch.lerp(x0, x0_prev, -0.5 / r)
                    x = torch.add(x.mul(a), d, alpha=b)
                elif solver == "dpmsolver-2" and t.sigma > 0.0:
                    m = mids[i]
                    eps_s = (x - s.alpha * x0) / s.sigma
                    eh_half = math.exp(s.lam - m.lam)
                    u = x.mul(m.alpha / s.alpha).add_(eps_s, alpha=-m.sigma * (1.0 / eh_half - 1.0))
                    u = ctx.impose(u)
                    x0_m = self._x0(ctx, u, ctx.network(u, t_mids[i]), m, t_mids[i])
                    nfe += 1
                    eps_m = (u - m.alpha * x0_m) / m.sigma
                    x = x.mul(t.alpha / s.alpha).add_(eps_m, alpha=-t.sigma * (1.0 / eh - 1.0))
                else:
                    x = torch.add(x.mul(a), x0, alpha=b)
                x0_prev, h_prev = x0, t.lam - s.lam
            if c > 0.0:
                x = x.add(step_noise[k], alpha=c)
            x = ctx.record(ctx.impose(x))
        return ctx.result(x, nfe, grid[-2].t)
