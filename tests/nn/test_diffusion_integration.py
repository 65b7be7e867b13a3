"""Every denoiser x every diffusion family: a few training steps, then sampling with two solvers
(rectified flow has one solver, Euler, so it samples at two step counts), with classifier-free and
classifier guidance through the networks' null path and ``log_prob``."""

from __future__ import annotations

import pytest
import torch

from dmzoo.nn import HalfJannerUNet1d, MLPClassifier, MLPCondition, ObsHistoryCondition
from nn_specs import IDS, SPECS

diffusion = pytest.importorskip("dmzoo.diffusion")

FAMILIES = {
    "vp": (lambda net, enc: diffusion.VPDiffusion(net, enc), [("ddim", 3), ("dpmsolver++2m", 3)]),
    "vp_discrete": (lambda net, enc: diffusion.VPDiffusion(net, enc, discrete_steps=100, prediction="data"),
                    [("ddpm", 3), ("sde-dpmsolver++2m", 3)]),
    "edm": (lambda net, enc: diffusion.EDMDiffusion(net, enc), [("euler", 3), ("heun", 2)]),
    "rectified_flow": (lambda net, enc: diffusion.RectifiedFlow(net, enc), [("euler", 2), ("euler", 4)]),
}


def _encoder(spec):
    """A raw condition and an encoder producing the spec's condition embedding (dropout on, for CFG)."""
    if len(spec.cond_shape) == 2:  # token conditions: an observation history of 2 steps
        steps, dim = spec.cond_shape
        return ObsHistoryCondition(obs_dim=5, obs_steps=steps, embed_dim=dim, flatten=False, dropout=0.25), (steps, 5)
    return MLPCondition(in_dim=5, embed_dim=spec.cond_shape[0], hidden_dims=(8,), dropout=0.25), (5,)


def _build(spec, family):
    torch.manual_seed(0)
    encoder, raw_shape = _encoder(spec)
    model = FAMILIES[family][0](spec.build(), encoder)
    return model, raw_shape


@pytest.mark.parametrize("family", list(FAMILIES))
@pytest.mark.parametrize("spec", SPECS, ids=IDS)
def test_trains_and_samples_with_two_solvers(spec, family):
    model, raw_shape = _build(spec, family)
    g = torch.Generator().manual_seed(1)
    x0 = torch.randn(8, *spec.x_shape, generator=g)
    cond = torch.randn(8, *raw_shape, generator=g)
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    before = [p.detach().clone() for p in model.denoiser.parameters()]
    for _ in range(3):
        opt.zero_grad()
        loss = model.loss(x0, condition=cond)
        assert loss.dim() == 0 and torch.isfinite(loss)
        loss.backward()
        opt.step()
    assert all((p - q).abs().max() > 0 for p, q in zip(model.denoiser.parameters(), before))
    model.eval()
    prior = torch.zeros(4, *spec.x_shape)
    for solver, steps in FAMILIES[family][1]:
        out = model.sample(prior, solver=solver, steps=steps, condition=cond[:4], generator=torch.Generator().manual_seed(3))
        again = model.sample(prior, solver=solver, steps=steps, condition=cond[:4], generator=torch.Generator().manual_seed(3))
        assert out.x.shape == prior.shape and out.x.dtype == torch.float32 and torch.isfinite(out.x).all()
        torch.testing.assert_close(out.x, again.x, rtol=0, atol=0)
    guided = model.sample(prior, solver=FAMILIES[family][1][0][0], steps=2, condition=cond[:4],
                          guidance=diffusion.Guidance(w_cfg=2.0), generator=torch.Generator().manual_seed(3))
    assert guided.x.shape == prior.shape and torch.isfinite(guided.x).all()


@pytest.mark.parametrize("spec", [s for s in SPECS if s.name in ("Janner_UNet1d", "LNResnet")], ids=["Janner_UNet1d", "LNResnet"])
def test_classifier_guidance_uses_log_prob(spec):
    model, raw_shape = _build(spec, "vp")
    torch.manual_seed(0)
    if len(spec.x_shape) == 2:
        clf = HalfJannerUNet1d(x_dim=spec.x_shape[1], horizon=spec.x_shape[0], model_dim=8, emb_dim=8, dim_mult=(1, 2))
    else:
        clf = MLPClassifier(x_dim=spec.x_shape[0], emb_dim=8, hidden_dims=(16,))
    model.eval()
    prior = torch.zeros(4, *spec.x_shape)
    cond = torch.randn(4, *raw_shape)
    kwargs = dict(solver="ddim", steps=3, condition=cond, generator=torch.Generator().manual_seed(3))
    plain = model.sample(prior, **kwargs)
    kwargs["generator"] = torch.Generator().manual_seed(3)
    guided = model.sample(prior, guidance=diffusion.Guidance(classifier=clf, w_cg=1.0), **kwargs)
    assert guided.log_p is not None and guided.log_p.shape == (4,)
    assert (guided.x - plain.x).abs().max() > 0  # the value gradient moved the samples
