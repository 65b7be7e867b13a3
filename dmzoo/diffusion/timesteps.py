"""Sampling step schedules: where a solver evaluates the network between the noisiest and the cleanest time.

``uniform`` spaces the points evenly in time, ``quad`` (``power`` with exponent 2) packs them
near the data end, ``logsnr`` spaces them evenly in the half log-SNR lambda (DPM-Solver's choice).
For a discrete-time model the points are distinct integer levels in ``[1, T]`` followed by level 0,
so ``steps == T`` calls the network once at every level (none is wasted).
"""

from __future__ import annotations

import torch

from .schedules import DiscreteSchedule, NoiseSchedule

STEP_SCHEDULES = ("uniform", "quad", "power", "logsnr")


def _check(kind: str, steps: int, power: float) -> None:
    if kind not in STEP_SCHEDULES:
        raise ValueError(f"unknown step schedule {kind!r}; choose one of {list(STEP_SCHEDULES)}")
    if not isinstance(steps, int) or steps < 1:
        raise ValueError(f"steps must be a positive int, got {steps!r}")
    if kind == "power" and power <= 0:
        raise ValueError(f"the power step schedule needs a positive exponent, got {power}")


def continuous_times(schedule: NoiseSchedule, steps: int, kind: str = "uniform", t_start: float | None = None,
                     power: float = 2.0) -> torch.Tensor:
    """``steps + 1`` decreasing times (float64) from ``t_start`` (default ``t_max``) to ``t_min``."""
    _check(kind, steps, power)
    t_hi = schedule.t_max if t_start is None else float(t_start)
    t_lo = schedule.t_min
    if not t_lo < t_hi <= schedule.t_max:
        raise ValueError(f"start time must lie in ({t_lo}, {schedule.t_max}], got {t_hi}")
    u = torch.linspace(1.0, 0.0, steps + 1, dtype=torch.float64)  # 1 = noisy end
    if kind == "uniform":
        return t_lo + (t_hi - t_lo) * u
    if kind in ("quad", "power"):
        p = 2.0 if kind == "quad" else power
        return t_lo + (t_hi - t_lo) * u**p
    lam_hi = schedule.lambda_(torch.tensor(t_lo, dtype=torch.float64))
    lam_lo = schedule.lambda_(torch.tensor(t_hi, dtype=torch.float64))
    times = schedule.inverse_lambda(lam_lo + (lam_hi - lam_lo) * (1.0 - u))
    times[0], times[-1] = t_hi, t_lo  # exact end points despite round-off of the inversion
    return times


def _distinct_levels(levels: torch.Tensor, top: int) -> torch.Tensor:
    """Round to integers in [1, top], strictly decreasing: collisions are pushed to free neighbours."""
    n = levels.round().long().clamp(1, top).tolist()
    for i in range(len(n) - 2, -1, -1):  # from the clean end upward
        n[i] = max(n[i], n[i + 1] + 1)
    n[0] = min(n[0], top)
    for i in range(1, len(n)):  # and back down if the top overflowed
        n[i] = min(n[i], n[i - 1] - 1)
    return torch.tensor(n, dtype=torch.long)


def discrete_levels(schedule: DiscreteSchedule, steps: int, kind: str = "uniform", level_start: int | None = None,
                    power: float = 2.0) -> torch.Tensor:
    """``steps`` distinct decreasing levels in ``[1, level_start]`` followed by level 0 (``steps + 1`` points)."""
    _check(kind, steps, power)
    top = schedule.T if level_start is None else int(level_start)
    if not 1 <= top <= schedule.T:
        raise ValueError(f"start level must lie in [1, {schedule.T}], got {top}")
    if steps > top:
        raise ValueError(f"a discrete model with {top} levels to go cannot take {steps} steps; use steps <= {top}")
    u = torch.linspace(1.0, 0.0, steps, dtype=torch.float64) if steps > 1 else torch.ones(1, dtype=torch.float64)
    if kind == "uniform":
        levels = 1 + (top - 1) * u
    elif kind in ("quad", "power"):
        levels = 1 + (top - 1) * u ** (2.0 if kind == "quad" else power)
    else:
        lam = schedule.lambda_[1 : top + 1]  # decreasing in the level
        target = lam[-1] + (lam[0] - lam[-1]) * (1.0 - u)
        # nearest level by lambda: lambda is monotone, so search on its negation (increasing)
        idx = torch.searchsorted(-lam, -target).clamp(0, top - 1)
        prev = (idx - 1).clamp(0, top - 1)
        closer_prev = (lam[prev] - target).abs() < (lam[idx] - target).abs()
        levels = torch.where(closer_prev, prev, idx).to(torch.float64) + 1
    levels = _distinct_levels(levels, top)
    return torch.cat([levels, torch.zeros(1, dtype=torch.long)])
