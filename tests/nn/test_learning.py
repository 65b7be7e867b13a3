"""Slow: every denoiser learns a conditional toy task with rectified flow.

The data is ``x = y * ones + 0.05 noise`` with a condition ``y`` in {-1, +1}. A network that
ignores its condition can put at most half of its samples near the right mode, so the check is
that at least 75 % of the samples land within 0.5 (mean absolute error) of ``y``; measured after
400 steps: 83 % (Pearce_MLP), 94-95 % (Pearce_Transformer, SfBC_UNet), 97-100 % (the others).
"""

from __future__ import annotations

import pytest
import torch

from dmzoo.nn import MLPCondition, ObsHistoryCondition
from nn_specs import IDS, SPECS

diffusion = pytest.importorskip("dmzoo.diffusion")


@pytest.mark.slow
@pytest.mark.parametrize("spec", SPECS, ids=IDS)
def test_denoiser_learns_a_conditional_two_mode_task(spec):
    torch.manual_seed(0)
    if len(spec.cond_shape) == 2:
        steps, dim = spec.cond_shape
        encoder = ObsHistoryCondition(obs_dim=1, obs_steps=steps, embed_dim=dim, flatten=False)

        def raw(y):
            return y[:, None, None].expand(-1, steps, 1)
    else:
        encoder = MLPCondition(1, spec.cond_shape[0], hidden_dims=(16,))

        def raw(y):
            return y[:, None]
    # GroupNorm needs >= 2 channels per group to keep a signal that is constant over the horizon.
    # The U-Nets train with two levels at horizon 4 to cut their cost (any even horizon is valid then).
    unet = "UNet1d" in spec.name
    overrides = dict(model_dim=16, emb_dim=16, dim_mult=(1, 2)) if unet else {}
    shape = (4, spec.x_shape[1]) if unet else spec.x_shape
    model = diffusion.RectifiedFlow(spec.build(**overrides), encoder)
    opt = torch.optim.Adam(model.parameters(), lr=2e-3)
    view = (-1,) + (1,) * len(shape)
    g = torch.Generator().manual_seed(0)
    for _ in range(400):
        y = torch.randint(0, 2, (64,), generator=g).float() * 2 - 1
        x0 = y.view(view) * torch.ones(64, *shape) + 0.05 * torch.randn(64, *shape, generator=g)
        loss = model.loss(x0, condition=raw(y), generator=g)
        opt.zero_grad()
        loss.backward()
        opt.step()
    model.eval()
    y = torch.tensor([1.0, -1.0] * 32)
    out = model.sample(torch.zeros(64, *shape), solver="euler", steps=10, condition=raw(y),
                       generator=torch.Generator().manual_seed(1)).x
    close = ((out - y.view(view)).abs().flatten(1).mean(dim=1) < 0.5).float().mean().item()
    assert close >= 0.75, f"only {close:.0%} of the samples are near their condition's mode"
