"""Sampling features shared by the families: masks, guidance, warm start, Diffusion-X, prediction switch."""

import math

import pytest
import torch
from oracles import (ConditionalGaussianVP, ConsistencyOracle, EDMOracle, FlowOracle, GaussianMixture,
                     QuadraticClassifier, VPOracle, moment_tolerance)
from torch import nn

from dmzoo.diffusion import (VP_SOLVERS, ConsistencyModel, EDMDiffusion, Guidance, RectifiedFlow, VPDiffusion,
                             WarmStart)
from dmzoo.nn.base import IdentityCondition

GAUSS = GaussianMixture([1.0], [[1.0, -0.5]], [[[0.5, 0.3], [0.3, 0.4]]])
MIXTURE = GaussianMixture([0.3, 0.7], [[-1.5], [1.5]], [[[0.09]], [[0.09]]])


def vp_model(g=GAUSS, prediction="noise", discrete=None, **kw):
    ref = []
    model = VPDiffusion(VPOracle(g, ref, prediction), discrete_steps=discrete, prediction=prediction, **kw)
    ref.append(model)
    return model


def all_families():
    """(model, solver) for every solver of every family, on the 2-D Gaussian."""
    out = [(vp_model(), s) for s in VP_SOLVERS] + [(vp_model(discrete=20), s) for s in VP_SOLVERS]
    out += [(EDMDiffusion(EDMOracle(GAUSS, 0.5)), s) for s in ("euler", "heun")]
    out += [(RectifiedFlow(FlowOracle(GAUSS)), "euler"), (RectifiedFlow(FlowOracle(GAUSS), discrete_steps=20), "euler")]
    out += [(ConsistencyModel(ConsistencyOracle(GAUSS, 0.5, 0.002)), "consistency")]
    return out


@pytest.mark.parametrize("model,solver", all_families())
def test_masked_entries_stay_bit_exact(model, solver):
    gen = torch.Generator().manual_seed(0)
    prior = torch.randn(64, 2, generator=gen) * 3.0
    mask = torch.tensor([[1.0, 0.0]])
    out = model.sample(prior, solver=solver, steps=4, fix_mask=mask, generator=gen, return_trajectory=True)
    assert torch.equal(out.x[:, 0], prior[:, 0])
    assert torch.equal(out.trajectory[:, :, 0], prior[None, :, 0].expand(out.trajectory.shape[0], -1))
    assert not torch.equal(out.x[:, 1], prior[:, 1])
    assert out.trajectory.shape == (5, 64, 2) and torch.equal(out.trajectory[-1], out.x)


@pytest.mark.parametrize("solver", VP_SOLVERS)
def test_noise_and_data_prediction_give_the_same_samples(solver):
    xs = []
    for prediction in ("noise", "data"):
        gen = torch.Generator().manual_seed(7)
        xs.append(vp_model(prediction=prediction).sample(torch.zeros(256, 2), solver=solver, steps=10, generator=gen).x)
    assert torch.allclose(xs[0], xs[1], atol=1e-9, rtol=0)


def conditional_model(null="zeros"):
    ref = []
    model = VPDiffusion(ConditionalGaussianVP(GAUSS.cov[0], ref), condition_encoder=IdentityCondition(2, null=null))
    ref.append(model)
    return model


def test_classifier_free_guidance_weights():
    model, n = conditional_model(), 20000
    c = torch.tensor([[1.0, -1.0]]).expand(n, 2)
    def run(w, condition=c):
        gen = torch.Generator().manual_seed(3)
        guidance = None if w is None else Guidance(w_cfg=w)
        return model.sample(torch.zeros(n, 2), "ddim", 50, condition=condition, guidance=guidance, generator=gen).x
    conditional = run(None)
    assert torch.equal(run(1.0), conditional)  # w_cfg = 1 is the conditional model
    assert torch.allclose(run(0.0), run(None, torch.zeros(n, 2)), atol=1e-12)  # w_cfg = 0: the null condition
    # Same-covariance Gaussians: the guided score is that of N(w c, S), so the mean extrapolates.
    tol_mean, _ = moment_tolerance(GAUSS.cov[0], n)
    assert torch.all((run(2.5).mean(0) - 2.5 * c[0]).abs() < tol_mean + 0.01)
    assert torch.all((conditional.mean(0) - c[0]).abs() < tol_mean + 0.01)


def test_null_condition_at_sampling_equals_dropout_at_training():
    enc = IdentityCondition(2, dropout=0.5, null="learned")
    with torch.no_grad():
        enc.null_embedding.copy_(torch.tensor([0.25, -4.0]))
    model = VPDiffusion(nn.Identity(), condition_encoder=enc)
    cond = torch.randn(512, 2)
    torch.manual_seed(0)
    emb = model.encode_training_condition(cond, 512)
    dropped = (emb == enc.null_embedding).all(1)
    assert 150 < int(dropped.sum()) < 362  # Binomial(512, 0.5) within 9 standard deviations
    assert torch.equal(emb[~dropped], cond[~dropped])
    null_at_sampling = enc(cond, torch.zeros(512, dtype=torch.bool))
    assert torch.equal(emb[dropped], null_at_sampling[dropped])


@pytest.mark.parametrize("model,solver", [(vp_model(), "ddim"), (vp_model(), "ddpm"), (vp_model(), "dpmsolver++2m"),
                                          (vp_model(discrete=50), "ddim"), (EDMDiffusion(EDMOracle(GAUSS, 0.5)), "heun")])
def test_classifier_guidance_moves_samples_to_higher_log_p(model, solver):
    edm = isinstance(model, EDMDiffusion)
    classifier = QuadraticClassifier(torch.tensor([3.0, 3.0]), (lambda t: torch.exp(4 * t)) if edm else None)
    def run(w):
        gen = torch.Generator().manual_seed(5)
        g = Guidance(classifier=classifier, w_cg=w)
        return model.sample(torch.zeros(4096, 2), solver, 20, guidance=g, generator=gen)
    base, guided = run(0.0), run(0.5)
    assert guided.log_p.shape == (4096,)
    assert float(guided.log_p.mean()) > float(base.log_p.mean()) + 0.5
    if not edm:
        assert torch.allclose(guided.log_p, classifier.log_prob(guided.x, None))


@pytest.mark.parametrize("model,solver", [(vp_model(), "ddim"), (vp_model(discrete=20), "ddpm"),
                                          (EDMDiffusion(EDMOracle(GAUSS, 0.5)), "euler"),
                                          (RectifiedFlow(FlowOracle(GAUSS)), "euler"),
                                          (ConsistencyModel(ConsistencyOracle(GAUSS, 0.5, 0.002)), "consistency")])
def test_warm_start(model, solver):
    reference = GAUSS.sample(256, torch.Generator().manual_seed(1))
    out = model.sample(torch.zeros(256, 2), solver, 3, warm_start=WarmStart(reference, 0.0))
    assert torch.equal(out.x, reference)
    near = model.sample(torch.zeros(256, 2), solver, 2, warm_start=WarmStart(reference, 0.1),
                        generator=torch.Generator().manual_seed(2)).x
    far = model.sample(torch.zeros(256, 2), solver, 2, generator=torch.Generator().manual_seed(2)).x
    assert float((near - reference).norm(dim=1).mean()) < 0.5 * float((far - reference).norm(dim=1).mean())


def mixture_log_density(x):
    var = MIXTURE.cov[:, 0, 0]
    comp = torch.log(MIXTURE.w) - 0.5 * (x - MIXTURE.mu[:, 0]) ** 2 / var - 0.5 * torch.log(2 * math.pi * var)
    return torch.logsumexp(comp, dim=1)


@pytest.mark.parametrize("model,solver", [(vp_model(MIXTURE, discrete=10), "ddim"),
                                          (vp_model(MIXTURE, discrete=10), "ddpm"),
                                          (vp_model(MIXTURE), "dpmsolver++2m"),
                                          (EDMDiffusion(EDMOracle(MIXTURE, 0.5)), "euler"),
                                          (RectifiedFlow(FlowOracle(MIXTURE)), "euler")])
def test_diffusion_x_raises_likelihood(model, solver):
    def run(extra):
        return model.sample(torch.zeros(4096, 1), solver, 5, diffusion_x_steps=extra,
                            generator=torch.Generator().manual_seed(4))
    plain, extra = run(0), run(8)
    assert extra.nfe == plain.nfe + 8
    assert float(mixture_log_density(extra.x).mean()) > float(mixture_log_density(plain.x).mean())


def test_temperature_scales_the_initial_noise():
    model = vp_model()
    cold = model.sample(torch.zeros(512, 2), "ddim", 10, temperature=0.0).x
    assert torch.allclose(cold, cold[:1].expand_as(cold))
    spread = [float(model.sample(torch.zeros(4096, 2), "ddim", 10, temperature=t,
                                 generator=torch.Generator().manual_seed(0)).x.std(0).sum()) for t in (0.5, 1.0)]
    assert spread[0] < 0.8 * spread[1]


def test_generator_makes_samples_reproducible():
    model = vp_model()
    a = model.sample(torch.zeros(8, 2), "ddpm", 10, generator=torch.Generator().manual_seed(11)).x
    b = model.sample(torch.zeros(8, 2), "ddpm", 10, generator=torch.Generator().manual_seed(11)).x
    c = model.sample(torch.zeros(8, 2), "ddpm", 10, generator=torch.Generator().manual_seed(12)).x
    assert torch.equal(a, b) and not torch.equal(a, c)


class TinyDenoiser(nn.Module):
    def __init__(self, dim=2, hidden=32):
        super().__init__()
        self.net = nn.Sequential(nn.Linear(dim + 1, hidden), nn.Mish(), nn.Linear(hidden, dim))

    def forward(self, x, t, condition=None):
        return self.net(torch.cat([x, t[:, None].to(x.dtype)], 1))


@pytest.mark.parametrize("family", ["vp", "edm", "flow"])
def test_sampling_with_gradients_reaches_the_network(family):
    net = TinyDenoiser()
    model = {"vp": VPDiffusion(net, discrete_steps=5), "edm": EDMDiffusion(net), "flow": RectifiedFlow(net)}[family]
    solver = {"vp": "ddpm", "edm": "heun", "flow": "euler"}[family]
    assert not model.sample(torch.zeros(4, 2), solver, 3).x.requires_grad
    x = model.sample(torch.zeros(4, 2), solver, 3, enable_grad=True).x
    x.pow(2).sum().backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in net.parameters())


def test_data_prediction_clipping_bounds_samples():
    model = vp_model(prediction="data", discrete=10, x_min=-0.2, x_max=0.2)
    x = model.sample(torch.zeros(256, 2), "ddim", 10).x
    assert x.abs().max() <= 0.2 + 1e-12


def test_loss_masks_weights_and_reduction():
    model = VPDiffusion(TinyDenoiser(), discrete_steps=10)
    x0 = torch.randn(16, 2)
    assert float(model.loss(x0, fix_mask=torch.ones(1, 2)).detach()) == 0.0
    assert float(model.loss(x0, loss_weight=torch.zeros(16, 2)).detach()) == 0.0
    assert model.loss(x0, reduction="none").shape == (16,)
    for m in (EDMDiffusion(TinyDenoiser()), RectifiedFlow(TinyDenoiser()), ConsistencyModel(TinyDenoiser())):
        assert float(m.loss(x0, fix_mask=torch.ones(1, 2)).detach()) == 0.0
        assert float(m.loss(x0).detach()) > 0.0


def test_consistency_training_curriculum():
    model = ConsistencyModel(TinyDenoiser(), total_training_steps=1000)
    # iCT: N(k) = min(s0 2^floor(k / K'), s1) + 1 with K' = floor(1000 / (log2(1280 / 10) + 1)) = 125
    assert [model.num_scales(k) for k in (0, 124, 125, 250, 999)] == [11, 11, 21, 41, 1281]
    model.train()
    model.loss(torch.randn(8, 2))
    model.loss(torch.randn(8, 2))
    assert int(model.training_iteration) == 2 and "training_iteration" in model.state_dict()


def test_clear_errors():
    model = vp_model(discrete=10)
    cases = [
        (lambda: model.sample(torch.zeros(4, 2), "ddim2", 5), "unknown solver 'ddim2'"),
        (lambda: model.sample(torch.zeros(4, 2), "ddim", 0), "steps must be a positive int"),
        (lambda: model.sample(torch.zeros(4, 2), "ddim", 11), "cannot take 11 steps"),
        (lambda: model.sample(torch.zeros(4, 2), "ddim", 5, fix_mask=torch.ones(3, 2)), "does not broadcast"),
        (lambda: model.sample(torch.zeros(4, 2), "ddim", 5, guidance=Guidance(w_cfg=2.0)), "needs a condition"),
        (lambda: model.sample(torch.zeros(4, 2), "ddim", 5, condition=torch.zeros(4, 2)), "no condition_encoder"),
        (lambda: model.sample(torch.zeros(4, 2), "ddim", 5, step_schedule="cubic"), "unknown step schedule"),
        (lambda: model.sample(torch.zeros(4, 2), "ddim", 5, noise=torch.zeros(4, 3)), "noise of shape"),
        (lambda: model.loss(torch.zeros(4, 2), fix_mask=torch.ones(4, 3)), "does not broadcast"),
        (lambda: Guidance(w_cg=1.0), "needs a classifier"),
        (lambda: WarmStart(torch.zeros(1, 2), 1.5), "warm start level"),
        (lambda: VPDiffusion(nn.Identity(), prediction="velocity"), "prediction must be"),
        (lambda: VPDiffusion(nn.Identity(), schedule="sigmoid"), "unknown noise schedule"),
        (lambda: RectifiedFlow(FlowOracle(GAUSS)).sample(torch.zeros(4, 2), "euler", 5, guidance=Guidance(
            classifier=QuadraticClassifier(torch.zeros(2)), w_cg=1.0)), "does not support classifier guidance"),
        (lambda: EDMDiffusion(EDMOracle(GAUSS, 0.5)).sample(torch.zeros(4, 2), "ddim", 5), "choose one of"),
    ]
    for call, message in cases:
        with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(")", r"\)")):
            call()
