"""What every diffusion family shares: option checking, conditioning, guidance, masks and the output.

A family (VP, EDM, rectified flow, consistency) subclasses :class:`DiffusionModel` and implements
its own ``loss`` and solver loops; the loops call the helpers of :class:`SamplingContext`, which
hold everything that does not depend on the family (classifier-free guidance in one batched network
call, classifier-guidance gradients, re-imposing frozen entries, the noise draws).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn


@dataclass(frozen=True)
class Guidance:
    """How to steer sampling.

    ``w_cfg``: classifier-free guidance weight, ``pred = uncond + w_cfg (cond - uncond)``; 1 means the
    conditional model alone, 0 the unconditional one. ``classifier``: a module with
    ``log_prob(x_t, t) -> (batch,)``; its gradient, scaled by ``w_cg``, shifts the score.
    """

    w_cfg: float = 1.0
    classifier: nn.Module | None = None
    w_cg: float = 0.0

    def __post_init__(self) -> None:
        if self.w_cg != 0.0 and self.classifier is None:
            raise ValueError(f"w_cg={self.w_cg} needs a classifier; pass Guidance(classifier=..., w_cg=...)")
        if self.classifier is not None and not hasattr(self.classifier, "log_prob"):
            raise ValueError(f"the classifier {type(self.classifier).__name__} has no log_prob(x, t) method")


@dataclass(frozen=True)
class WarmStart:
    """Start from a previous sample noised to ``level`` (0 = clean, 1 = the full noise level)."""

    sample: torch.Tensor
    level: float

    def __post_init__(self) -> None:
        if not 0.0 <= self.level <= 1.0:
            raise ValueError(f"warm start level must lie in [0, 1], got {self.level}")


@dataclass
class SampleOutput:
    """A sampling result: ``x``; ``log_p`` of the classifier on the final sample (when guided);
    ``trajectory`` (steps + 1, *x.shape) when requested; ``nfe``, the number of network calls."""

    x: torch.Tensor
    log_p: torch.Tensor | None = None
    trajectory: torch.Tensor | None = None
    nfe: int = 0


def _first_tensor(condition: "torch.Tensor | dict[str, torch.Tensor]") -> torch.Tensor:
    """The condition itself, or the first array of a dict condition (images + low-dim observations)."""
    return next(iter(condition.values())) if isinstance(condition, dict) else condition


def _doubled(condition: "torch.Tensor | dict[str, torch.Tensor]") -> "torch.Tensor | dict[str, torch.Tensor]":
    """The condition stacked twice along the batch (conditional and null rows of classifier-free guidance)."""
    if isinstance(condition, dict):
        return {k: torch.cat([v, v]) for k, v in condition.items()}
    return torch.cat([condition, condition])


def _check_broadcast(name: str, value: torch.Tensor | None, shape: torch.Size) -> None:
    if value is None:
        return
    try:
        ok = torch.broadcast_shapes(value.shape, shape) == shape
    except RuntimeError:
        ok = False
    if not ok:
        raise ValueError(f"{name} of shape {tuple(value.shape)} does not broadcast to the sample shape {tuple(shape)}")


def reduce_loss(err: torch.Tensor, fix_mask: torch.Tensor | None, loss_weight: torch.Tensor | None,
                reduction: str) -> torch.Tensor:
    """Weight an element-wise error, drop frozen entries, and reduce (``mean`` or per-sample ``none``)."""
    if loss_weight is not None:
        err = err * loss_weight
    if fix_mask is not None:
        err = err * (1.0 - fix_mask.to(err.dtype))
    if reduction == "mean":
        return err.mean()
    if reduction == "none":
        return err.reshape(err.shape[0], -1).mean(1)
    raise ValueError(f"unknown reduction {reduction!r}; choose 'mean' or 'none'")


class SamplingContext:
    """Per-call sampling state shared by all solver loops of all families."""

    def __init__(self, model: "DiffusionModel", prior: torch.Tensor, condition: torch.Tensor | None,
                 fix_mask: torch.Tensor | None, guidance: Guidance | None, generator: torch.Generator | None,
                 temperature: float = 1.0, return_trajectory: bool = False) -> None:
        self.model, self.shape, self.generator = model, prior.shape, generator
        self.temperature = float(temperature)
        self.trajectory: list[torch.Tensor] | None = [] if return_trajectory else None
        self.device, self.dtype = prior.device, prior.dtype
        guidance = guidance or Guidance()
        self.classifier, self.w_cg = guidance.classifier, float(guidance.w_cg)
        self.w_cfg = float(guidance.w_cfg)
        self.cfg = False
        self.cond = None
        self.rows = prior.shape[0]
        if condition is not None:
            if model.condition_encoder is None:
                raise ValueError("a condition was given but the model has no condition_encoder")
            batch = prior.shape[0]
            cond_batch = _first_tensor(condition).shape[0]
            if cond_batch != batch:
                raise ValueError(f"condition batch {cond_batch} does not match the sample batch {batch}")
            if self.w_cfg != 1.0:
                # Conditional and unconditional rows in one network call; the null rows go through the
                # same encoder path that condition dropout uses at training.
                keep = torch.cat([torch.ones(batch, dtype=torch.bool, device=self.device),
                                  torch.zeros(batch, dtype=torch.bool, device=self.device)])
                self.cond = model.condition_encoder(_doubled(condition), keep)
                self.cfg, self.rows = True, 2 * batch
            else:
                self.cond = model.condition_encoder(condition)
        elif self.w_cfg != 1.0:
            raise ValueError(f"classifier-free guidance (w_cfg={self.w_cfg}) needs a condition")
        self.mask = None
        if fix_mask is not None:
            self.mask = fix_mask.to(device=self.device).bool().expand(self.shape)
            self.known = prior

    def time(self, t: float | torch.Tensor) -> torch.Tensor:
        """The network's time input for one solver point, batched (twice for classifier-free guidance)."""
        return torch.as_tensor(t, dtype=self.dtype, device=self.device).expand(self.rows)

    def times(self, ts: list[float]) -> list[torch.Tensor]:
        """Time inputs for all solver points, built once per (points, batch, device, dtype) and reused, so
        the solver loop allocates nothing for them."""
        key = (tuple(ts), self.rows, self.device, self.dtype)
        cache = self.model.__dict__.setdefault("_time_input_cache", {})
        if key not in cache:
            if len(cache) > 64:
                cache.clear()
            cache[key] = list(torch.tensor(ts, dtype=self.dtype, device=self.device)[:, None].expand(-1, self.rows))
        return cache[key]

    def network(self, x: torch.Tensor, t_in: torch.Tensor, x_in: torch.Tensor | None = None) -> torch.Tensor:
        """The denoiser's raw output at ``x`` (fed as ``x_in`` if the family rescales it), with CFG applied."""
        x_in = x if x_in is None else x_in
        if not self.cfg:
            return self.model.denoiser(x_in, t_in, self.cond)
        out = self.model.denoiser(torch.cat([x_in, x_in]), t_in, self.cond)
        cond, uncond = out.chunk(2)
        return torch.lerp(uncond, cond, self.w_cfg)

    def classifier_grad(self, x: torch.Tensor, t_in: torch.Tensor) -> torch.Tensor:
        """``w_cg * d log p(y | x_t, t) / d x_t`` (gradients of the classifier only, never of the sampler)."""
        with torch.enable_grad():
            x_in = x.detach().requires_grad_(True)
            log_p = self.classifier.log_prob(x_in, t_in[: self.shape[0]])
            (grad,) = torch.autograd.grad(log_p.sum(), x_in)
        return grad * self.w_cg

    def final_log_p(self, x: torch.Tensor, t_last: float) -> torch.Tensor | None:
        if self.classifier is None:
            return None
        with torch.no_grad():
            return self.classifier.log_prob(x, self.time(t_last)[: self.shape[0]])

    def impose(self, x: torch.Tensor) -> torch.Tensor:
        """Re-impose the frozen entries of the prior exactly (bit for bit)."""
        return x if self.mask is None else torch.where(self.mask, self.known, x)

    def noise(self, *leading: int) -> torch.Tensor:
        return torch.randn(*leading, *self.shape, generator=self.generator, device=self.device, dtype=self.dtype)

    def record(self, x: torch.Tensor) -> torch.Tensor:
        """Keep ``x`` in the trajectory when one was requested; returns ``x``."""
        if self.trajectory is not None:
            self.trajectory.append(x)
        return x

    def result(self, x: torch.Tensor, nfe: int, log_p_time: float | None = None) -> SampleOutput:
        log_p = None if log_p_time is None else self.final_log_p(x, log_p_time)
        trajectory = torch.stack(self.trajectory) if self.trajectory is not None else None
        return SampleOutput(x, log_p, trajectory, nfe)


class DiffusionModel(nn.Module):
    """Base of the diffusion families: a denoiser network, an optional condition encoder, option checks,
    and the sampling entry point; a family implements ``loss`` and ``_solve``."""

    solvers: tuple[str, ...] = ()
    step_schedules: tuple[str, ...] = ("uniform",)  # the first is the default
    default_solver: str = ""
    default_steps: int = 10
    family: str = "diffusion"
    supports_classifier_guidance: bool = True
    supports_diffusion_x: bool = True

    def __init__(self, denoiser: nn.Module, condition_encoder: nn.Module | None = None) -> None:
        super().__init__()
        self.denoiser = denoiser
        self.condition_encoder = condition_encoder

    # ----------------------------------------------------------------- training helpers
    def encode_training_condition(self, condition: torch.Tensor | None, batch: int,
                                  generator: torch.Generator | None = None) -> torch.Tensor | None:
        """Encode the condition with the encoder's dropout: dropped rows take the null embedding."""
        if condition is None:
            return None
        if self.condition_encoder is None:
            raise ValueError("a condition was given but the model has no condition_encoder")
        p = float(getattr(self.condition_encoder, "dropout", 0.0))
        if p <= 0.0:
            return self.condition_encoder(condition)
        keep = torch.rand(batch, generator=generator, device=_first_tensor(condition).device) >= p
        return self.condition_encoder(condition, keep)

    def check_training_inputs(self, x0: torch.Tensor, fix_mask: torch.Tensor | None,
                              loss_weight: torch.Tensor | None, noise: torch.Tensor | None) -> None:
        if x0.dim() < 2:
            raise ValueError(f"x0 must be (batch, ...) with at least 2 dims, got shape {tuple(x0.shape)}")
        _check_broadcast("fix_mask", fix_mask, x0.shape)
        _check_broadcast("loss_weight", loss_weight, x0.shape)
        if noise is not None and noise.shape != x0.shape:
            raise ValueError(f"noise of shape {tuple(noise.shape)} must match x0 of shape {tuple(x0.shape)}")

    # ----------------------------------------------------------------- sampling
    def sample(self, prior: torch.Tensor, solver: str | None = None, steps: int | None = None,
               condition: torch.Tensor | None = None, fix_mask: torch.Tensor | None = None,
               guidance: Guidance | None = None, temperature: float = 1.0, diffusion_x_steps: int = 0,
               warm_start: WarmStart | None = None, generator: torch.Generator | None = None,
               step_schedule: str | None = None, enable_grad: bool = False, return_trajectory: bool = False,
               noise: torch.Tensor | None = None) -> SampleOutput:
        """Draw samples shaped like ``prior``; entries where ``fix_mask`` is 1 are copied from ``prior``.

        ``solver``/``steps`` default to the family's (``default_solver``, ``default_steps``);
        ``temperature`` scales the initial noise; ``noise`` replaces its standard-normal draw (the
        source sample of a flow); ``warm_start`` starts from a previous sample noised to a level;
        ``diffusion_x_steps`` adds denoising iterations at the last level; ``enable_grad`` keeps the
        graph so a loss can back-propagate through the sampler (DQL).
        """
        solver = self.default_solver if solver is None else solver
        steps = self.default_steps if steps is None else steps
        step_schedule = self.step_schedules[0] if step_schedule is None else step_schedule
        self.check_sampling_inputs(prior, solver, steps, fix_mask, guidance, temperature, diffusion_x_steps,
                                   warm_start, noise, step_schedule)
        with torch.set_grad_enabled(enable_grad):
            ctx = SamplingContext(self, prior, condition, fix_mask, guidance, generator, temperature, return_trajectory)
            if warm_start is not None and warm_start.level == 0.0:
                return ctx.result(ctx.impose(warm_start.sample.clone()), 0)
            z = ctx.noise() if noise is None else noise
            if temperature != 1.0:
                z = z * temperature
            return self._solve(ctx, solver, steps, step_schedule, z, warm_start, diffusion_x_steps)

    def _solve(self, ctx: SamplingContext, solver: str, steps: int, step_schedule: str, z: torch.Tensor,
               warm_start: WarmStart | None, diffusion_x_steps: int) -> SampleOutput:
        """Run the family's solver from the temperature-scaled initial draw ``z``."""
        raise NotImplementedError

    def check_sampling_inputs(self, prior: torch.Tensor, solver: str, steps: int, fix_mask: torch.Tensor | None,
                              guidance: Guidance | None, temperature: float, diffusion_x_steps: int,
                              warm_start: WarmStart | None, noise: torch.Tensor | None,
                              step_schedule: str) -> None:
        if step_schedule not in self.step_schedules:
            raise ValueError(f"unknown step schedule {step_schedule!r} for {type(self).__name__}; "
                             f"choose one of {list(self.step_schedules)}")
        if diffusion_x_steps and not self.supports_diffusion_x:
            raise ValueError(f"diffusion_x_steps is not defined for {type(self).__name__}")
        if solver not in self.solvers:
            raise ValueError(f"unknown solver {solver!r} for {type(self).__name__}; choose one of {list(self.solvers)}")
        if not isinstance(steps, int) or isinstance(steps, bool) or steps < 1:
            raise ValueError(f"steps must be a positive int, got {steps!r}")
        if prior.dim() < 2:
            raise ValueError(f"prior must be (batch, ...) with at least 2 dims, got shape {tuple(prior.shape)}")
        _check_broadcast("fix_mask", fix_mask, prior.shape)
        if guidance is not None and guidance.classifier is not None and not self.supports_classifier_guidance:
            raise ValueError(f"{type(self).__name__} does not support classifier guidance; use classifier-free guidance")
        if temperature < 0:
            raise ValueError(f"temperature must be >= 0, got {temperature}")
        if not isinstance(diffusion_x_steps, int) or diffusion_x_steps < 0:
            raise ValueError(f"diffusion_x_steps must be an int >= 0, got {diffusion_x_steps!r}")
        if warm_start is not None and warm_start.sample.shape != prior.shape:
            raise ValueError(f"warm start sample of shape {tuple(warm_start.sample.shape)} must match the prior "
                             f"shape {tuple(prior.shape)}")
        if noise is not None and noise.shape != prior.shape:
            raise ValueError(f"noise of shape {tuple(noise.shape)} must match the prior shape {tuple(prior.shape)}")
