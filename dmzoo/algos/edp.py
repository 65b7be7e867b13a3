"""Efficient Diffusion Policy (Kang et al. 2023): DQL with a one-step action approximation.

DQL back-propagates the Q loss through the whole sampling chain. EDP instead perturbs the
*dataset* action, ``a_t = alpha_t a + sigma_t eps``, and recovers an action from a single network
call: the data prediction

    a0_hat = (a_t - sigma_t eps_hat(a_t, t, s)) / alpha_t      (noise prediction)
    a0_hat = x0_hat(a_t, t, s)                                 (data prediction)

clipped to the action box. The same network call gives the score loss, so an actor iteration
costs one forward/backward pass whatever the solver. Sampling (critic targets and inference) uses
DPM-Solver++ at 15 steps on a 1000-level model, the paper's setting.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import torch

from dmzoo.diffusion import VPDiffusion

from .dql import DQL
from .registry import register_algorithm


def perturb(model: VPDiffusion, x0: torch.Tensor,
            generator: torch.Generator | None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """``(x_t, eps, t_in, (alpha, sigma))`` at a uniformly drawn noise level (the training distribution)."""
    b = x0.shape[0]
    if model.discrete:
        t_in = torch.randint(1, model.table.T + 1, (b,), generator=generator).to(torch.float64)
    else:
        s = model.schedule
        t_in = s.t_min + (s.t_max - s.t_min) * torch.rand(b, generator=generator, dtype=torch.float64)
    alpha, sigma = model.marginal(t_in)
    view = (b,) + (1,) * (x0.dim() - 1)
    alpha = alpha.to(x0.device, x0.dtype).view(view)
    sigma = sigma.to(x0.device, x0.dtype).view(view)
    eps = torch.randn(x0.shape, generator=generator, dtype=x0.dtype).to(x0.device)
    return alpha * x0 + sigma * eps, eps, t_in.to(x0.device, x0.dtype), torch.stack([alpha, sigma])


def one_step_action(model: VPDiffusion, xt: torch.Tensor, out: torch.Tensor, alpha: torch.Tensor,
                    sigma: torch.Tensor) -> torch.Tensor:
    """The data prediction from one network output ``out`` at ``x_t`` (either prediction type), clipped."""
    x0 = out if model.prediction == "data" else (xt - sigma * out) / alpha
    return x0.clamp(-1.0, 1.0)


@register_algorithm("edp")
class EDP(DQL):
    """DQL with the one-step action approximation (see the module docstring); same arguments as DQL."""

    default_diffusion: dict[str, Any] = {"discrete_steps": 1000}
    default_sampling: dict[str, Any] = {"solver": "dpmsolver++2m", "steps": 15, "temperature": 0.5,
                                        "candidates": 50, "selection": "argmax"}
    default_train_sampling: dict[str, Any] = {"solver": "dpmsolver++2m", "steps": 15}

    def actor_losses(self, obs_n: torch.Tensor, action: torch.Tensor,
                     generator: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
        model = self.actor
        xt, eps, t_in, (alpha, sigma) = perturb(model, action, generator)
        out = model.denoiser(xt, t_in, model.condition_encoder(obs_n))
        target = eps if model.prediction == "noise" else action
        bc_loss = (out - target).pow(2).mean()
        return bc_loss, self.q_loss(obs_n, one_step_action(model, xt, out, alpha, sigma))

    @staticmethod
    def approximate(model: VPDiffusion, action: torch.Tensor, condition: torch.Tensor,
                    generator: torch.Generator | None = None) -> Mapping[str, torch.Tensor]:
        """The pieces of one approximation step (for inspection and tests)."""
        xt, eps, t_in, (alpha, sigma) = perturb(model, action, generator)
        out = model.denoiser(xt, t_in, model.condition_encoder(condition))
        return {"xt": xt, "eps": eps, "t": t_in, "alpha": alpha, "sigma": sigma, "out": out,
                "a0": one_step_action(model, xt, out, alpha, sigma)}
