"""Every denoiser: shapes, dtypes, gradients, determinism, conditioning, time range and errors."""

from __future__ import annotations

import pytest
import torch

from dmzoo.nn import DENOISERS, ChiTransformer, ChiUNet1d, DiT1d, JannerUNet1d, build_denoiser
from nn_specs import IDS, SPECS, perturb


@pytest.mark.parametrize("spec", SPECS, ids=IDS)
def test_output_shape_and_dtype(spec):
    torch.manual_seed(0)
    net = spec.build()
    x, t, c = spec.inputs()
    out = net(x, t, c)
    assert out.shape == x.shape and out.dtype == torch.float32
    net64 = net.double()
    out64 = net64(x.double(), t.double(), c.double())
    assert out64.shape == x.shape and out64.dtype == torch.float64
    net16 = net.to(torch.bfloat16)  # time embeddings are computed in float32, then cast
    out16 = net16(x.bfloat16(), (t * 1000).bfloat16(), c.bfloat16())
    assert out16.dtype == torch.bfloat16 and torch.isfinite(out16.float()).all()


@pytest.mark.parametrize("spec", SPECS, ids=IDS)
def test_gradients_reach_every_parameter(spec):
    torch.manual_seed(0)
    net = perturb(spec.build())
    x, t, c = spec.inputs(batch=6)
    net(x, t, c).square().mean().backward()
    dead = [n for n, p in net.named_parameters() if p.grad is None or not torch.any(p.grad != 0)]
    assert not dead, f"parameters without gradient: {dead}"


@pytest.mark.parametrize("spec", SPECS, ids=IDS)
def test_deterministic_under_fixed_seed(spec):
    outs = []
    for _ in range(2):
        torch.manual_seed(123)
        net = spec.build()  # train mode: dropout draws from the seeded generator too
        x, t, c = spec.inputs(generator=torch.Generator().manual_seed(7))
        outs.append(net(x, t, c))
    torch.testing.assert_close(outs[0], outs[1], rtol=0, atol=0)


@pytest.mark.parametrize("spec", SPECS, ids=IDS)
def test_condition_changes_output(spec):
    torch.manual_seed(0)
    net = perturb(spec.build()).eval()
    x, t, c = spec.inputs()
    out_a = net(x, t, c)
    out_b = net(x, t, c + 1.0)
    assert (out_a - out_b).abs().amax(dim=tuple(range(1, x.dim()))).min() > 1e-6, "some sample ignored its condition"


@pytest.mark.parametrize("spec", SPECS, ids=IDS)
def test_time_changes_output_and_any_real_time_works(spec):
    torch.manual_seed(0)
    net = perturb(spec.build()).eval()
    x, _, c = spec.inputs()
    # VP continuous, discrete levels, EDM c_noise = ln(sigma)/4 (negative), rectified flow.
    times = [torch.full((5,), v) for v in (0.0, 0.5, 1.0, 999.0, -1.5)]
    outs = [net(x, t, c) for t in times]
    assert all(torch.isfinite(o).all() for o in outs)
    assert (outs[0] - outs[1]).abs().max() > 1e-6
    assert (outs[0] - outs[4]).abs().max() > 1e-6


@pytest.mark.parametrize("spec", SPECS, ids=IDS)
def test_none_condition_means_zero_condition(spec):
    torch.manual_seed(0)
    net = perturb(spec.build()).eval()
    x, t, c = spec.inputs()
    torch.testing.assert_close(net(x, t, None), net(x, t, torch.zeros_like(c)))


@pytest.mark.parametrize("spec", SPECS, ids=IDS)
def test_unconditional_network_rejects_a_condition(spec):
    kwargs = {k: v for k, v in spec.kwargs.items() if k not in ("cond_dim", "n_cond_tokens")}
    net = build_denoiser(spec.name, **kwargs)
    x, t, c = spec.inputs()
    assert net(x, t).shape == x.shape
    with pytest.raises(ValueError, match="cond_dim=0"):
        net(x, t, c)


@pytest.mark.parametrize("spec", SPECS, ids=IDS)
def test_bad_shapes_give_clear_errors(spec):
    net = spec.build()
    x, t, c = spec.inputs()
    with pytest.raises(ValueError, match=r"got x of shape|expects x of shape"):
        net(torch.randn(*x.shape[:-1], x.shape[-1] + 1), t, c)
    with pytest.raises(ValueError, match="t of shape"):
        net(x, t[:3], c)
    with pytest.raises(ValueError, match="condition of shape"):
        net(x, t, torch.randn(x.shape[0], 11))


@pytest.mark.parametrize("cls", [JannerUNet1d, ChiUNet1d])
def test_unets_run_at_horizons_they_were_not_built_for(cls):
    torch.manual_seed(0)
    net = perturb(cls(x_dim=3, cond_dim=2, model_dim=8, emb_dim=8, dim_mult=(1, 2, 2))).eval()
    c = torch.randn(2, 2)
    for horizon in (4, 12, 16, 64):
        x = torch.randn(2, horizon, 3)
        out = net(x, torch.rand(2), c)
        assert out.shape == (2, horizon, 3)
    with pytest.raises(ValueError, match="divisible by 4, got horizon 10"):
        net(torch.randn(2, 10, 3), torch.rand(2), c)
    with pytest.raises(ValueError, match=r"\(batch, horizon, 3\)"):
        net(torch.randn(2, 8, 5), torch.rand(2), c)
    with pytest.raises(ValueError, match="odd kernel_size"):
        cls(x_dim=3, kernel_size=4)


@pytest.mark.parametrize("cls", [DiT1d, ChiTransformer])
def test_transformers_accept_shorter_horizons_and_reject_longer(cls):
    kwargs = dict(x_dim=3, max_horizon=8, d_model=16, n_heads=2)
    kwargs.update(depth=1) if cls is DiT1d else kwargs.update(n_layers=1)
    net = cls(**kwargs).eval()
    assert net(torch.randn(2, 5, 3), torch.rand(2)).shape == (2, 5, 3)
    with pytest.raises(ValueError, match="up to 8, got horizon 9"):
        net(torch.randn(2, 9, 3), torch.rand(2))


def test_dit_starts_as_zero_predictor():
    # adaLN-Zero: zero-initialised gates and head make an untrained DiT output exactly 0.
    net = DiT1d(x_dim=3, max_horizon=8, cond_dim=2, emb_dim=8, d_model=16, n_heads=2, depth=2)
    out = net(torch.randn(4, 8, 3), torch.rand(4), torch.randn(4, 2))
    assert torch.count_nonzero(out) == 0


def test_chi_transformer_masks_are_causal():
    torch.manual_seed(0)
    net = ChiTransformer(x_dim=3, max_horizon=6, cond_dim=2, n_cond_tokens=3, d_model=16, n_heads=2, n_layers=2, p_drop_attn=0.0)
    net = perturb(net).eval()
    x, t, c = torch.randn(2, 6, 3), torch.rand(2), torch.randn(2, 3, 2)
    base = net(x, t, c)
    x2 = x.clone()
    x2[:, 4:] += 1.0  # future actions
    torch.testing.assert_close(net(x2, t, c)[:, :4], base[:, :4])
    c2 = c.clone()
    c2[:, 2] += 1.0  # observation step 2 may only reach action steps >= 2
    changed = (net(x, t, c2) - base).abs().amax(dim=(0, 2))
    assert torch.all(changed[:2] == 0) and torch.all(changed[2:] > 0)
    acausal = perturb(ChiTransformer(x_dim=3, max_horizon=6, n_layers=1, d_model=16, n_heads=2, causal=False)).eval()
    out = acausal(x, t)
    assert (acausal(x2, t)[:, :4] - out[:, :4]).abs().max() > 0


def test_mlp_denoisers_accept_flattened_sequences():
    net = build_denoiser("LNResnet", x_dim=6, hidden_dim=16, emb_dim=8, n_blocks=1).eval()
    x = torch.randn(3, 2, 3)
    torch.testing.assert_close(net(x, torch.rand(3).zero_()), net(x.reshape(3, 6), torch.zeros(3)).reshape(3, 2, 3))


def test_registry_resolves_paper_and_class_names():
    expected = {
        "DQL_MLP": "DQLMlp", "LNResnet": "LNResnet", "Pearce_MLP": "PearceMlp", "Janner_UNet1d": "JannerUNet1d",
        "Chi_UNet1d": "ChiUNet1d", "DiT1d": "DiT1d", "Pearce_Transformer": "PearceTransformer",
        "Chi_Transformer": "ChiTransformer", "SfBC_UNet": "SfBCUNet",
    }
    for paper, cls_name in expected.items():
        assert DENOISERS.get(paper).__name__ == cls_name
        assert DENOISERS.get(cls_name).__name__ == cls_name
        assert DENOISERS.get(paper.lower()).__name__ == cls_name
    assert len(DENOISERS.classes()) == 9
    with pytest.raises(ValueError, match="unknown denoiser 'UNet3d'"):
        build_denoiser("UNet3d")
    with pytest.raises(ValueError, match=r"unknown argument\(s\) \['hiden_dim'\]"):
        build_denoiser("DQL_MLP", x_dim=3, hiden_dim=8)


def test_dit_token_condition_cross_attends_to_every_token():
    torch.manual_seed(0)
    net = perturb(DiT1d(x_dim=3, max_horizon=8, cond_dim=4, n_cond_tokens=3, emb_dim=8, d_model=16, n_heads=2, depth=1)).eval()
    x, t, c = torch.randn(2, 8, 3), torch.rand(2), torch.randn(2, 3, 4)
    base = net(x, t, c)
    for k in range(3):
        c2 = c.clone()
        c2[:, k] += 1.0
        assert (net(x, t, c2) - base).abs().amax(dim=(1, 2)).min() > 0, f"token {k} is ignored"
    with pytest.raises(ValueError, match=r"\(2, 3, 4\)"):
        net(x, t, torch.randn(2, 2, 4))
    with pytest.raises(ValueError, match="needs cond_dim > 0"):
        DiT1d(x_dim=3, max_horizon=8, n_cond_tokens=2)
