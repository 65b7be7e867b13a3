"""Exact denoisers for Gaussian-mixture data, in the parametrisation each diffusion family's network uses.

For data ``sum_k pi_k N(mu_k, S_k)`` and ``x_t = alpha x0 + sigma eps``, ``x_t | k ~ N(alpha mu_k,
alpha^2 S_k + sigma^2 I)`` and ``E[x0 | x_t, k] = mu_k + alpha S_k C_k^-1 (x_t - alpha mu_k)``; the
responsibilities weigh the components. Every quantity a network regresses (noise, data, EDM's F,
the rectified-flow velocity, the consistency function of a single Gaussian) follows in closed form.
"""

from __future__ import annotations

import math

import torch
from torch import nn


class GaussianMixture:
    def __init__(self, weights, means, covs) -> None:
        self.w = torch.as_tensor(weights, dtype=torch.float64)
        self.mu = torch.as_tensor(means, dtype=torch.float64)
        self.cov = torch.as_tensor(covs, dtype=torch.float64)
        self.dim = self.mu.shape[1]

    @property
    def mean(self) -> torch.Tensor:
        return (self.w[:, None] * self.mu).sum(0)

    @property
    def covariance(self) -> torch.Tensor:
        m = self.mean
        d = self.mu - m
        return (self.w[:, None, None] * (self.cov + d[:, :, None] * d[:, None, :])).sum(0)

    def sample(self, n: int, generator: torch.Generator) -> torch.Tensor:
        k = torch.multinomial(self.w, n, replacement=True, generator=generator)
        chol = torch.linalg.cholesky(self.cov)
        z = torch.randn(n, self.dim, generator=generator, dtype=torch.float64)
        return self.mu[k] + torch.einsum("nij,nj->ni", chol[k], z)

    def posterior_mean(self, x: torch.Tensor, alpha: torch.Tensor, sigma: torch.Tensor) -> torch.Tensor:
        """E[x0 | x_t = x] for per-row alpha, sigma (shape (n,)); closed form, cheap enough for big batches."""
        x = x.to(torch.float64)
        a, s = alpha.to(torch.float64).reshape(-1, 1), sigma.to(torch.float64).reshape(-1, 1)
        if len(self.w) == 1:  # one Gaussian: shrink along the eigenvectors of S
            lam, u = self._eig
            y = (x - a * self.mu[0]) @ u
            return self.mu[0] + (y * (a * lam / (a * a * lam + s * s))) @ u.T
        if self.dim != 1:
            raise ValueError("the oracle handles one Gaussian in any dimension or a mixture in one dimension")
        var = self.cov[:, 0, 0][None]  # (1, K)
        c = a * a * var + s * s
        diff = x - a * self.mu[:, 0][None]  # (n, K)
        logp = torch.log(self.w)[None] - 0.5 * diff * diff / c - 0.5 * torch.log(c)
        r = torch.softmax(logp, dim=1)
        return (r * (self.mu[:, 0][None] + a * var * diff / c)).sum(1, keepdim=True)

    @property
    def _eig(self):
        if not hasattr(self, "_eig_cache"):
            self._eig_cache = torch.linalg.eigh(self.cov[0])
        return self._eig_cache


def gaussian_flow_map(g: GaussianMixture, x_start: torch.Tensor, a0: float, s0: float, a1: float, s1: float) -> torch.Tensor:
    """Exact probability-flow ODE map of a single Gaussian from (alpha0, sigma0) to (alpha1, sigma1).

    In the eigenbasis of S, ``(x - alpha mu) / sqrt(alpha^2 lambda + sigma^2)`` is constant along the flow.
    """
    lam, u = torch.linalg.eigh(g.cov[0])
    y = (x_start.to(torch.float64) - a0 * g.mu[0]) @ u
    y = y * torch.sqrt((a1**2 * lam + s1**2) / (a0**2 * lam + s0**2))
    return a1 * g.mu[0] + y @ u.T


class VPOracle(nn.Module):
    """Exact noise or data prediction for a VPDiffusion model (reads alpha, sigma from the model)."""

    def __init__(self, g: GaussianMixture, model_ref: list, prediction: str) -> None:
        super().__init__()
        self.g, self.model_ref, self.prediction = g, model_ref, prediction
        self.calls, self.times = 0, []

    def forward(self, x, t, condition=None):
        self.calls += 1
        self.times.append(float(t[0]))
        same = bool((t == t[0]).all())  # solvers feed one time per call: evaluate the schedule once
        alpha, sigma = self.model_ref[0].marginal(t[:1] if same else t)
        x0 = self.g.posterior_mean(x, alpha, sigma)
        if self.prediction == "data":
            return x0.to(x.dtype)
        return ((x.to(torch.float64) - alpha.reshape(-1, 1) * x0) / sigma.reshape(-1, 1)).to(x.dtype)


class EDMOracle(nn.Module):
    """Exact network F of EDM's preconditioning: D = c_skip x + c_out F(c_in x, ln(sigma)/4)."""

    def __init__(self, g: GaussianMixture, sigma_data: float) -> None:
        super().__init__()
        self.g, self.sd = g, sigma_data

    def forward(self, x_in, c_noise, condition=None):
        sigma = torch.exp(4.0 * c_noise.to(torch.float64))
        c_in = 1.0 / torch.sqrt(sigma**2 + self.sd**2)
        x = x_in.to(torch.float64) / c_in[:, None]
        d = self.g.posterior_mean(x, torch.ones_like(sigma), sigma)
        c_skip = self.sd**2 / (sigma**2 + self.sd**2)
        c_out = sigma * self.sd / torch.sqrt(sigma**2 + self.sd**2)
        return ((d - c_skip[:, None] * x) / c_out[:, None]).to(x_in.dtype)


class FlowOracle(nn.Module):
    """Exact rectified-flow velocity v = E[x0 - x1 | x_t] with x_t = (1 - t) x0 + t x1, x1 ~ N(0, I)."""

    def __init__(self, g: GaussianMixture) -> None:
        super().__init__()
        self.g = g

    def forward(self, x, t, condition=None):
        t = t.to(torch.float64)
        x64 = x.to(torch.float64)
        x0 = self.g.posterior_mean(x64, 1.0 - t, t)
        eps = (x64 - (1.0 - t)[:, None] * x0) / t[:, None].clamp_min(1e-12)
        return (x0 - eps).to(x.dtype)


class ConsistencyOracle(nn.Module):
    """Exact consistency network F for one Gaussian: f(x; sigma) = flow map from sigma to sigma_min."""

    def __init__(self, g: GaussianMixture, sigma_data: float, sigma_min: float) -> None:
        super().__init__()
        self.g, self.sd, self.smin = g, sigma_data, sigma_min

    def forward(self, x_in, c_noise, condition=None):
        sigma = torch.exp(4.0 * c_noise.to(torch.float64))
        x = x_in.to(torch.float64) * torch.sqrt(sigma**2 + self.sd**2)[:, None]
        lam, u = torch.linalg.eigh(self.g.cov[0])
        y = (x - self.g.mu[0]) @ u
        y = y * torch.sqrt((lam + self.smin**2) / (lam[None] + sigma[:, None] ** 2))
        f = self.g.mu[0] + y @ u.T
        c_skip = self.sd**2 / ((sigma - self.smin) ** 2 + self.sd**2)
        c_out = (sigma - self.smin) * self.sd / torch.sqrt(self.sd**2 + sigma**2)
        return ((f - c_skip[:, None] * x) / c_out[:, None]).to(x_in.dtype)


class QuadraticClassifier(nn.Module):
    """log p(y | x_t) = -|x - target|^2 / (2 (1 + s^2)), a Gaussian likelihood widened by the noise level.

    ``noise_of_t`` maps the network time to the noise level s (None: s = 0), as a classifier trained
    on noisy inputs would flatten at high noise.
    """

    def __init__(self, target: torch.Tensor, noise_of_t=None) -> None:
        super().__init__()
        self.register_buffer("target", target)
        self.noise_of_t = noise_of_t

    def log_prob(self, x, t):
        scale = 1.0 if self.noise_of_t is None or t is None else 1.0 + self.noise_of_t(t).view(-1, 1) ** 2
        return -0.5 * (((x - self.target) ** 2) / scale).reshape(x.shape[0], -1).sum(1)


def fitted_slope(steps, errors) -> float:
    ls, le = torch.log(torch.tensor(steps, dtype=torch.float64)), torch.log(torch.tensor(errors, dtype=torch.float64))
    ls = ls - ls.mean()
    return float((ls * (le - le.mean())).sum() / (ls * ls).sum())


def moment_tolerance(cov: torch.Tensor, n: int, z: float = 5.0) -> tuple[torch.Tensor, torch.Tensor]:
    """z standard errors of the sample mean and sample covariance entries of n Gaussian draws."""
    var = torch.diagonal(cov)
    se_mean = torch.sqrt(var / n)
    se_cov = torch.sqrt((var[:, None] * var[None, :] + cov**2) / n)
    return z * se_mean, z * se_cov


__all__ = ["GaussianMixture", "VPOracle", "EDMOracle", "FlowOracle", "ConsistencyOracle", "QuadraticClassifier",
           "gaussian_flow_map", "fitted_slope", "moment_tolerance", "math"]


class ConditionalGaussianVP(nn.Module):
    """Exact noise prediction for data N(c, S) given the condition embedding c (the null embedding 0 gives N(0, S))."""

    def __init__(self, cov: torch.Tensor, model_ref: list) -> None:
        super().__init__()
        self.cov, self.model_ref = torch.as_tensor(cov, dtype=torch.float64), model_ref
        self.eig = torch.linalg.eigh(self.cov)

    def forward(self, x, t, condition=None):
        alpha, sigma = self.model_ref[0].marginal(t[:1])
        a, s = float(alpha), float(sigma)
        mu = torch.zeros_like(x) if condition is None else condition.to(torch.float64)
        lam, u = self.eig
        y = (x.to(torch.float64) - a * mu) @ u
        x0 = mu + (y * (a * lam / (a * a * lam + s * s))) @ u.T
        return ((x - a * x0) / s).to(x.dtype)
