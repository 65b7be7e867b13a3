"""Every solver, fed the exact denoiser of Gaussian / Gaussian-mixture data, reproduces the data law.

Tolerances: 5 standard errors of the sample statistic for N draws (see ``moment_tolerance``); the
step counts are large enough that the discretisation bias (measured: < 0.012 on covariance entries
at 400 steps for the first-order SDE solvers) stays inside that band.
"""

import math

import pytest
import torch
from oracles import (ConsistencyOracle, EDMOracle, FlowOracle, GaussianMixture, VPOracle, moment_tolerance)

from dmzoo.diffusion import (VP_SOLVERS, ConsistencyModel, EDMDiffusion, RectifiedFlow, VPDiffusion)

GAUSS = GaussianMixture([1.0], [[1.0, -0.5]], [[[0.5, 0.3], [0.3, 0.4]]])
MIXTURE = GaussianMixture([0.3, 0.7], [[-1.5], [1.5]], [[[0.09]], [[0.09]]])
N = 20000


def vp_model(g, prediction="noise", discrete=None, schedule="linear"):
    ref = []
    model = VPDiffusion(VPOracle(g, ref, prediction), schedule=schedule, discrete_steps=discrete, prediction=prediction)
    ref.append(model)
    return model


def assert_moments(x, g):
    tol_mean, tol_cov = moment_tolerance(g.covariance, x.shape[0])
    assert torch.all((x.mean(0) - g.mean).abs() < tol_mean), (x.mean(0), g.mean)
    assert torch.all((x.T.cov() - g.covariance).abs() < tol_cov), (x.T.cov(), g.covariance)


def assert_mixture_weight(x, g):
    p = float(g.w[1])
    se = math.sqrt(p * (1 - p) / x.shape[0])
    assert abs(float((x[:, 0] > 0).double().mean()) - p) < 5 * se


@pytest.mark.parametrize("solver", VP_SOLVERS)
@pytest.mark.parametrize("schedule", ["linear", "cosine"])
def test_vp_continuous_matches_gaussian(solver, schedule):
    gen = torch.Generator().manual_seed(1)
    steps = 200 if solver == "dpmsolver-2" else 400
    x = vp_model(GAUSS, schedule=schedule).sample(torch.zeros(N, 2), solver=solver, steps=steps, generator=gen).x
    assert_moments(x, GAUSS)


@pytest.mark.parametrize("solver", VP_SOLVERS)
def test_vp_discrete_matches_mixture_weights(solver):
    gen = torch.Generator().manual_seed(2)
    model = vp_model(MIXTURE, discrete=200)
    x = model.sample(torch.zeros(N, 1), solver=solver, steps=200 if solver != "dpmsolver-2" else 100, generator=gen).x
    assert_mixture_weight(x, MIXTURE)
    # each mode keeps its spread (component std 0.3)
    assert abs(float(x[x[:, 0] > 0, 0].std()) - 0.3) < 0.03


@pytest.mark.parametrize("solver,steps", [("euler", 200), ("heun", 40)])
def test_edm_matches_gaussian_and_mixture(solver, steps):
    gen = torch.Generator().manual_seed(3)
    assert_moments(EDMDiffusion(EDMOracle(GAUSS, 0.5)).sample(torch.zeros(N, 2), solver, steps, generator=gen).x, GAUSS)
    assert_mixture_weight(EDMDiffusion(EDMOracle(MIXTURE, 0.5)).sample(torch.zeros(N, 1), solver, steps,
                                                                        generator=gen).x, MIXTURE)


@pytest.mark.parametrize("discrete", [None, 400])
def test_rectified_flow_matches_gaussian_and_mixture(discrete):
    gen = torch.Generator().manual_seed(4)
    assert_moments(RectifiedFlow(FlowOracle(GAUSS), discrete_steps=discrete).sample(
        torch.zeros(N, 2), steps=400, generator=gen).x, GAUSS)
    assert_mixture_weight(RectifiedFlow(FlowOracle(MIXTURE), discrete_steps=discrete).sample(
        torch.zeros(N, 1), steps=400, generator=gen).x, MIXTURE)


@pytest.mark.parametrize("steps", [1, 2, 4])
def test_consistency_sampling_with_exact_consistency_function(steps):
    gen = torch.Generator().manual_seed(5)
    model = ConsistencyModel(ConsistencyOracle(GAUSS, 0.5, 0.002))
    assert_moments(model.sample(torch.zeros(N, 2), steps=steps, generator=gen).x, GAUSS)


def test_discrete_model_with_T_steps_calls_network_at_every_level():
    model = vp_model(GAUSS, discrete=10)
    for solver in ("ddpm", "ddim", "dpmsolver++2m"):
        model.denoiser.times.clear()
        out = model.sample(torch.zeros(4, 2), solver=solver, steps=10)
        assert out.nfe == 10
        assert model.denoiser.times == [float(n) for n in range(10, 0, -1)]


def test_step_schedules_are_distinct_and_bounded():
    model = vp_model(GAUSS, discrete=50)
    for kind in ("uniform", "quad", "logsnr"):
        for steps in (1, 3, 7, 50):
            model.denoiser.times.clear()
            model.sample(torch.zeros(2, 2), solver="ddim", steps=steps, step_schedule=kind)
            seen = model.denoiser.times
            assert len(seen) == steps and len(set(seen)) == steps
            assert seen[0] == 50.0 and all(1 <= t <= 50 for t in seen) and seen == sorted(seen, reverse=True)
