"""Noise schedules of the variance-preserving (VP) diffusion: ``x_t = alpha_t x_0 + sigma_t eps``.

A continuous schedule gives ``alpha(t)`` and ``sigma(t)`` for ``t`` in ``[t_min, t_max]`` and the
inverse of the half log-SNR ``lambda(t) = log(alpha_t / sigma_t)`` (DPM-Solver steps uniformly in
lambda). A :class:`DiscreteSchedule` is a table of ``alpha_bar_n = alpha_n^2`` for levels
``n = 0..T`` (level 0 is clean data); it is built from a continuous schedule or from custom betas.
All schedules work in float64 on the host: sampling coefficients are computed once per call, never
inside the network loop.
"""

from __future__ import annotations

import math

import torch


class NoiseSchedule:
    """A continuous VP schedule. Subclass and implement :meth:`log_alpha` to plug in a custom one.

    ``sigma`` follows from variance preservation (``alpha^2 + sigma^2 = 1``). :meth:`inverse_lambda`
    defaults to bisection, which is exact enough (1e-12) for any monotone schedule.
    """

    t_min: float = 1e-3
    t_max: float = 1.0

    def log_alpha(self, t: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def alpha(self, t: torch.Tensor) -> torch.Tensor:
        return torch.exp(self.log_alpha(t))

    def sigma(self, t: torch.Tensor) -> torch.Tensor:
        return torch.sqrt(-torch.expm1(2.0 * self.log_alpha(t)))

    def lambda_(self, t: torch.Tensor) -> torch.Tensor:
        """Half log-SNR, ``log(alpha_t / sigma_t)``; strictly decreasing in ``t``."""
        log_a = self.log_alpha(t)
        return log_a - 0.5 * torch.log(-torch.expm1(2.0 * log_a))

    def inverse_lambda(self, lam: torch.Tensor) -> torch.Tensor:
        lo = torch.full_like(lam, 0.0, dtype=torch.float64)
        hi = torch.full_like(lam, self.t_max, dtype=torch.float64)
        lam = lam.to(torch.float64)
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            too_noisy = self.lambda_(mid) < lam  # lambda decreases with t: go earlier
            hi = torch.where(too_noisy, mid, hi)
            lo = torch.where(too_noisy, lo, mid)
        return 0.5 * (lo + hi)


class LinearSchedule(NoiseSchedule):
    """VP-SDE with linear ``beta(t) = beta_min + t (beta_max - beta_min)`` (Song et al. 2021)."""

    def __init__(self, beta_min: float = 0.1, beta_max: float = 20.0, t_min: float = 1e-3) -> None:
        if not 0 < beta_min < beta_max:
            raise ValueError(f"need 0 < beta_min < beta_max, got beta_min={beta_min}, beta_max={beta_max}")
        self.beta_min, self.beta_max, self.t_min, self.t_max = float(beta_min), float(beta_max), float(t_min), 1.0

    def log_alpha(self, t: torch.Tensor) -> torch.Tensor:
        return -0.25 * t**2 * (self.beta_max - self.beta_min) - 0.5 * t * self.beta_min

    def inverse_lambda(self, lam: torch.Tensor) -> torch.Tensor:
        # log_alpha = -0.5 log(1 + e^{-2 lam}); solve the quadratic in t.
        lam = lam.to(torch.float64)
        log_alpha = -0.5 * torch.logaddexp(torch.zeros_like(lam), -2.0 * lam)
        db = self.beta_max - self.beta_min
        disc = self.beta_min**2 - 4.0 * db * log_alpha
        return -4.0 * log_alpha / (self.beta_min + torch.sqrt(disc))


class CosineSchedule(NoiseSchedule):
    """Cosine schedule (Nichol & Dhariwal 2021), ``s = 0.008``; ``t_max = 0.9946`` keeps lambda finite."""

    def __init__(self, s: float = 0.008, t_max: float = 0.9946, t_min: float = 1e-3) -> None:
        if not 0 < t_max < 1:
            raise ValueError(f"cosine schedule needs 0 < t_max < 1, got {t_max}")
        self.s, self.t_max, self.t_min = float(s), float(t_max), float(t_min)
        self._log_alpha_0 = math.log(math.cos(self.s / (1.0 + self.s) * math.pi / 2.0))

    def log_alpha(self, t: torch.Tensor) -> torch.Tensor:
        return torch.log(torch.cos((t + self.s) / (1.0 + self.s) * math.pi / 2.0)) - self._log_alpha_0

    def inverse_lambda(self, lam: torch.Tensor) -> torch.Tensor:
        lam = lam.to(torch.float64)
        log_alpha = -0.5 * torch.logaddexp(torch.zeros_like(lam), -2.0 * lam)
        return 2.0 * (1.0 + self.s) / math.pi * torch.arccos(torch.exp(log_alpha + self._log_alpha_0)) - self.s


class DiscreteSchedule:
    """A table of ``alpha_bar_n`` for levels ``n = 0..T`` (``alpha_bar_0 = 1``: level 0 is clean data)."""

    def __init__(self, alphas_cumprod: torch.Tensor) -> None:
        ab = torch.as_tensor(alphas_cumprod, dtype=torch.float64).flatten()
        if ab.numel() < 1 or not torch.all((ab > 0) & (ab < 1)):
            raise ValueError("alphas_cumprod must hold T >= 1 values in (0, 1) for levels 1..T")
        if not torch.all(ab[1:] < ab[:-1]):
            raise ValueError("alphas_cumprod must be strictly decreasing (SNR falls with the level)")
        self.T = ab.numel()
        self.alpha_bar = torch.cat([torch.ones(1, dtype=torch.float64), ab])
        self.alpha = self.alpha_bar.sqrt()
        self.sigma = (1.0 - self.alpha_bar).sqrt()
        self.lambda_ = torch.log(self.alpha) - torch.log(self.sigma)  # +inf at level 0

    @classmethod
    def from_betas(cls, betas: torch.Tensor) -> "DiscreteSchedule":
        betas = torch.as_tensor(betas, dtype=torch.float64)
        if not torch.all((betas > 0) & (betas < 1)):
            raise ValueError("betas must lie in (0, 1)")
        return cls(torch.cumprod(1.0 - betas, 0))

    @classmethod
    def from_continuous(cls, schedule: NoiseSchedule, T: int) -> "DiscreteSchedule":
        """Level ``n`` is continuous time ``n / T * t_max``: the linear VP gives DDPM's betas 1e-4..0.02 at T=1000."""
        if T < 1:
            raise ValueError(f"the number of diffusion steps T must be >= 1, got {T}")
        t = torch.arange(1, T + 1, dtype=torch.float64) / T * schedule.t_max
        return cls(schedule.alpha(t) ** 2)


SCHEDULES = {"linear": LinearSchedule, "cosine": CosineSchedule}


def make_schedule(schedule: str | NoiseSchedule) -> NoiseSchedule:
    """A schedule by name (``linear``, ``cosine``) or a :class:`NoiseSchedule` instance as is."""
    if isinstance(schedule, NoiseSchedule):
        return schedule
    if schedule not in SCHEDULES:
        raise ValueError(f"unknown noise schedule {schedule!r}; choose one of {sorted(SCHEDULES)} or pass a NoiseSchedule")
    return SCHEDULES[schedule]()
