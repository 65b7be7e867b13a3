"""ODE solvers converge to the exact probability-flow map of Gaussian data at their expected order.

For one Gaussian the flow map is closed form (see ``gaussian_flow_map``), so the reference is exact.
The error is the RMS distance to it over 512 starting points; the slope of log error against log
steps is fitted over 16..128 steps (logSNR spacing for VP). Measured slopes in this setup, identical
for noise and data prediction: ddim / dpmsolver-1 / dpmsolver++1 -0.97, dpmsolver-2 -2.04,
dpmsolver++2m -1.93, EDM euler -0.99 (16..128 steps), EDM heun -2.15 (16..64 steps),
rectified-flow euler -0.97 (8..64 steps).
"""

import pytest
import torch
from oracles import EDMOracle, FlowOracle, GaussianMixture, VPOracle, fitted_slope, gaussian_flow_map

from dmzoo.diffusion import EDMDiffusion, RectifiedFlow, VPDiffusion

GAUSS = GaussianMixture([1.0], [[1.0, -0.5]], [[[0.5, 0.3], [0.3, 0.4]]])


def rms(a, b):
    return float(((a - b) ** 2).sum(1).mean().sqrt())


@pytest.mark.parametrize("solver,lo,hi", [("ddim", -1.15, -0.85), ("dpmsolver-1", -1.15, -0.85),
                                          ("dpmsolver++1", -1.15, -0.85), ("dpmsolver-2", -2.3, -1.75),
                                          ("dpmsolver++2m", -2.3, -1.75)])
@pytest.mark.parametrize("prediction", ["noise", "data"])
def test_vp_ode_order(solver, lo, hi, prediction):
    ref = []
    model = VPDiffusion(VPOracle(GAUSS, ref, prediction), prediction=prediction)
    ref.append(model)
    s = model.schedule
    x_t = torch.randn(512, 2, generator=torch.Generator().manual_seed(0))
    t_hi, t_lo = torch.tensor(s.t_max), torch.tensor(s.t_min)
    exact = gaussian_flow_map(GAUSS, x_t, float(s.alpha(t_hi)), float(s.sigma(t_hi)), float(s.alpha(t_lo)),
                              float(s.sigma(t_lo)))
    steps = [16, 32, 64, 128]
    errors = [rms(model.sample(torch.zeros(512, 2), solver=solver, steps=n, noise=x_t, step_schedule="logsnr").x, exact)
              for n in steps]
    slope = fitted_slope(steps, errors)
    assert lo < slope < hi, (slope, errors)


@pytest.mark.parametrize("solver,lo,hi", [("euler", -1.3, -0.8), ("heun", -2.8, -1.7)])
def test_edm_order(solver, lo, hi):
    model = EDMDiffusion(EDMOracle(GAUSS, 0.5))
    z = torch.randn(512, 2, generator=torch.Generator().manual_seed(0))
    exact = gaussian_flow_map(GAUSS, z * model.sigma_max, 1.0, model.sigma_max, 1.0, 0.0)
    steps = [16, 32, 64, 128] if solver == "euler" else [16, 32, 64]
    errors = [rms(model.sample(torch.zeros(512, 2), solver=solver, steps=n, noise=z).x, exact) for n in steps]
    slope = fitted_slope(steps, errors)
    assert lo < slope < hi, (slope, errors)


def test_rectified_flow_euler_order():
    model = RectifiedFlow(FlowOracle(GAUSS))
    x1 = torch.randn(512, 2, generator=torch.Generator().manual_seed(0))
    exact = gaussian_flow_map(GAUSS, x1, 0.0, 1.0, 1.0, 0.0)
    steps = [8, 16, 32, 64]
    errors = [rms(model.sample(torch.zeros(512, 2), steps=n, noise=x1).x, exact) for n in steps]
    slope = fitted_slope(steps, errors)
    assert -1.3 < slope < -0.8, (slope, errors)
