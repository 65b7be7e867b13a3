"""One small network per family, trained a few hundred steps on a 2-D toy, samples with every solver.

Data: two Gaussians at (-1, 0) and (1, 0), std 0.15, equal weights. A sample counts as "on the data"
when it lies within 0.45 (3 std) of a mode. Thresholds are loose on purpose (the nets are tiny and
briefly trained): they separate a working sampler from a broken one (a wrong coefficient scatters
the samples). Measured for the VP model over all eight solvers: on the data 0.58-0.97 at 10 steps
and 0.83-0.99 at 50 steps, mode balance within 0.09 of 1/2.
"""

import copy
import math

import pytest
import torch
from oracles import EDMOracle, GaussianMixture
from torch import nn

from dmzoo.diffusion import VP_SOLVERS, ConsistencyModel, EDMDiffusion, RectifiedFlow, VPDiffusion

MODES = torch.tensor([[-1.0, 0.0], [1.0, 0.0]])


@pytest.fixture(autouse=True)
def float32():
    old = torch.get_default_dtype()
    torch.set_default_dtype(torch.float32)
    yield
    torch.set_default_dtype(old)


def toy_data(n, gen):
    k = torch.randint(0, 2, (n,), generator=gen)
    return MODES[k] + 0.15 * torch.randn(n, 2, generator=gen)


class ToyDenoiser(nn.Module):
    """MLP on [x, sinusoidal(t)]: any real t works (VP levels, EDM log-sigma, flow time)."""

    def __init__(self, hidden=128, freqs=16):
        super().__init__()
        self.register_buffer("freqs", torch.exp(torch.linspace(math.log(0.02), math.log(50.0), freqs)))
        self.net = nn.Sequential(nn.Linear(2 + 2 * freqs, hidden), nn.SiLU(), nn.Linear(hidden, hidden), nn.SiLU(),
                                 nn.Linear(hidden, 2))

    def forward(self, x, t, condition=None):
        a = t[:, None] * self.freqs[None]
        return self.net(torch.cat([x, a.sin(), a.cos()], 1))


def train(model, steps=1500, lr=3e-3, seed=0):
    torch.manual_seed(seed)
    gen = torch.Generator().manual_seed(seed)
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    decay = torch.optim.lr_scheduler.CosineAnnealingLR(opt, steps)
    model.train()
    for _ in range(steps):
        loss = model.loss(toy_data(256, gen), generator=gen)
        opt.zero_grad()
        loss.backward()
        opt.step()
        decay.step()
    model.eval()
    return model


def check(x, on_data=0.8, balance=0.15):
    d = torch.cdist(x, MODES)
    assert torch.isfinite(x).all()
    assert float((d.min(1).values < 0.45).float().mean()) >= on_data
    assert abs(float((d.argmin(1) == 1).float().mean()) - 0.5) < balance


@pytest.fixture(scope="module")
def vp_models():
    return {d: train(VPDiffusion(ToyDenoiser(), discrete_steps=d)) for d in (None, 50)}


@pytest.mark.parametrize("discrete", [None, 50])
@pytest.mark.parametrize("solver", VP_SOLVERS)
def test_vp_one_model_every_solver(vp_models, discrete, solver):
    model = vp_models[discrete]
    with torch.no_grad():
        for steps, on_data in ((10, 0.5), (50, 0.75)):
            check(model.sample(torch.zeros(1000, 2), solver, steps, generator=torch.Generator().manual_seed(1)).x,
                  on_data=on_data)


def test_edm_and_flow_every_solver():
    edm = train(EDMDiffusion(ToyDenoiser()), steps=800)
    for solver, steps in (("euler", 40), ("heun", 20)):
        check(edm.sample(torch.zeros(1000, 2), solver, steps, generator=torch.Generator().manual_seed(1)).x)
    for discrete in (None, 100):
        flow = train(RectifiedFlow(ToyDenoiser(), discrete_steps=discrete))
        check(flow.sample(torch.zeros(1000, 2), "euler", 20, generator=torch.Generator().manual_seed(1)).x)


def test_consistency_training_samples_in_one_and_two_steps():
    model = train(ConsistencyModel(ToyDenoiser(), total_training_steps=1500), steps=1500, lr=1e-3)
    for steps in (1, 2):
        check(model.sample(torch.zeros(1000, 2), steps=steps, generator=torch.Generator().manual_seed(1)).x,
              on_data=0.6, balance=0.2)


def test_consistency_distillation_from_exact_edm_teacher():
    """Song et al. 2023's recipe: 18 levels, EMA target network at rate 0.95."""
    g = GaussianMixture([0.5, 0.5], [[-1.0], [1.0]], [[[0.0225]], [[0.0225]]])
    teacher = _Float32Teacher(EDMDiffusion(EDMOracle(g, 0.5)))
    student = ConsistencyModel(ToyDenoiser())
    target = copy.deepcopy(student).requires_grad_(False)
    torch.manual_seed(0)
    gen = torch.Generator().manual_seed(0)
    opt = torch.optim.Adam(student.parameters(), lr=1e-3)
    for _ in range(1500):
        x0 = toy_data(256, gen)
        # the exact teacher knows the first coordinate's mixture; the second coordinate of the data is 0
        x0 = torch.stack([x0[:, 0], torch.zeros(256)], 1)
        loss = student.distillation_loss(x0, teacher, num_scales=18, target_model=target, generator=gen)
        opt.zero_grad()
        loss.backward()
        opt.step()
        with torch.no_grad():
            for p_target, p in zip(target.parameters(), student.parameters()):
                p_target.lerp_(p, 0.05)
    x = student.sample(torch.zeros(1000, 2), steps=1, generator=torch.Generator().manual_seed(1)).x
    # measured: 0.6 of the samples within 0.45 of a mode (a blurred, unimodal student gets < 0.3)
    near = (x[:, 0].abs() - 1.0).abs() < 0.45
    assert float(near.float().mean()) >= 0.5 and float(x[:, 1].abs().mean()) < 0.3
    assert abs(float((x[:, 0] > 0).float().mean()) - 0.5) < 0.2


class _Float32Teacher(nn.Module):
    """The float64 exact 1-D teacher applied to the first coordinate; the second coordinate's data is 0."""

    def __init__(self, edm):
        super().__init__()
        self.edm, self.condition_encoder = edm, None

    def denoise(self, x, sigma, condition_embedding=None):
        d0 = self.edm.denoise(x[:, :1].double(), sigma.double()).float()
        return torch.cat([d0, torch.zeros_like(d0)], 1)


def test_reflow_straightens_the_flow():
    flow = train(RectifiedFlow(ToyDenoiser()), steps=800)
    x0, x1 = flow.reflow_pairs(torch.zeros(4096, 2), steps=50, generator=torch.Generator().manual_seed(2))
    reflowed = RectifiedFlow(ToyDenoiser())
    torch.manual_seed(0)
    opt = torch.optim.Adam(reflowed.parameters(), lr=3e-3)
    gen = torch.Generator().manual_seed(3)
    for _ in range(800):
        idx = torch.randint(0, 4096, (256,), generator=gen)
        loss = reflowed.loss(x0[idx], noise=x1[idx], generator=gen)
        opt.zero_grad()
        loss.backward()
        opt.step()
    z = torch.randn(1000, 2, generator=torch.Generator().manual_seed(4))
    with torch.no_grad():
        target = flow.sample(torch.zeros(1000, 2), "euler", 50, noise=z).x
        one_step_before = flow.sample(torch.zeros(1000, 2), "euler", 1, noise=z).x
        one_step_after = reflowed.sample(torch.zeros(1000, 2), "euler", 1, noise=z).x
    # reflow makes the one-step map approximate the many-step coupling much better
    assert (one_step_after - target).norm(dim=1).mean() < 0.5 * (one_step_before - target).norm(dim=1).mean()
    check(one_step_after, on_data=0.6, balance=0.2)
