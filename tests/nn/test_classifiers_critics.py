"""Classifiers / value heads for guidance, twin Q with targets, V network and inverse dynamics."""

from __future__ import annotations

import pytest
import torch

from dmzoo.nn import (
    CLASSIFIERS,
    HalfDiT1d,
    HalfJannerUNet1d,
    InverseDynamics,
    MLPClassifier,
    TwinQ,
    VNetwork,
    build_classifier,
)
from nn_specs import perturb

CLASSIFIER_CASES = [
    ("mlp", lambda out: MLPClassifier(x_dim=8, out_dim=out, cond_dim=3, emb_dim=8, hidden_dims=(16,)), (8,)),
    ("half_janner", lambda out: HalfJannerUNet1d(x_dim=2, horizon=8, out_dim=out, cond_dim=3, model_dim=8, emb_dim=8, dim_mult=(1, 2)), (8, 2)),
    ("half_dit", lambda out: HalfDiT1d(x_dim=2, max_horizon=8, out_dim=out, cond_dim=3, emb_dim=8, d_model=16, n_heads=2, depth=1), (8, 2)),
]


@pytest.mark.parametrize("name,factory,x_shape", CLASSIFIER_CASES, ids=[c[0] for c in CLASSIFIER_CASES])
def test_value_head_log_prob_is_the_value_and_has_an_x_gradient(name, factory, x_shape):
    torch.manual_seed(0)
    clf = perturb(factory(1)).eval()
    x = torch.randn(5, *x_shape, requires_grad=True)
    t, c = torch.rand(5), torch.randn(5, 3)
    logp = clf.log_prob(x, t, c)
    assert logp.shape == (5,)
    torch.testing.assert_close(logp, clf(x, t, c)[:, 0])
    (grad,) = torch.autograd.grad(logp.sum(), x)
    assert grad.shape == x.shape and grad.abs().amax(dim=tuple(range(1, x.dim()))).min() > 0
    assert (clf.log_prob(x, t, c + 1.0) - logp).abs().max() > 0  # the condition matters


@pytest.mark.parametrize("name,factory,x_shape", CLASSIFIER_CASES, ids=[c[0] for c in CLASSIFIER_CASES])
def test_categorical_log_prob_is_normalised(name, factory, x_shape):
    torch.manual_seed(0)
    clf = perturb(factory(3)).eval()
    x, t, c = torch.randn(4, *x_shape), torch.rand(4), torch.randn(4, 3)
    per_class = torch.stack([clf.log_prob(x, t, c, target=torch.full((4,), k)) for k in range(3)], dim=1)
    torch.testing.assert_close(per_class.exp().sum(dim=1), torch.ones(4))
    with pytest.raises(ValueError, match="needs a \\(batch,\\) target"):
        clf.log_prob(x, t, c)


def test_value_regressor_learns_a_linear_value():
    # y = sum(x) is representable, so 300 Adam steps must cut the MSE far below its start.
    torch.manual_seed(0)
    clf = MLPClassifier(x_dim=4, emb_dim=8, hidden_dims=(32, 32))
    opt = torch.optim.Adam(clf.parameters(), lr=3e-3)
    x = torch.randn(256, 4)
    y, t = x.sum(dim=1), torch.rand(256)
    first = clf.loss(x, t, y).item()
    for _ in range(300):
        opt.zero_grad()
        loss = clf.loss(x, t, y)
        loss.backward()
        opt.step()
    assert loss.item() < 0.1 * first


def test_half_janner_horizon_errors_and_registry():
    clf = HalfJannerUNet1d(x_dim=2, horizon=8, model_dim=8, emb_dim=8, dim_mult=(1, 2))
    with pytest.raises(ValueError, match="built for horizon 8, got horizon 16"):
        clf(torch.randn(2, 16, 2), torch.rand(2))
    # Odd horizons work: each strided down-sampling rounds the length up.
    assert HalfJannerUNet1d(x_dim=2, horizon=7, model_dim=8, emb_dim=8, dim_mult=(1, 2))(torch.randn(2, 7, 2), torch.rand(2)).shape == (2, 1)
    assert isinstance(build_classifier("HalfJannerUNet1d", x_dim=2, horizon=8, model_dim=8, emb_dim=8), HalfJannerUNet1d)
    assert CLASSIFIERS.get("half_dit1d") is HalfDiT1d


def test_twin_q_targets_start_equal_and_follow_by_polyak_averaging():
    torch.manual_seed(0)
    q = TwinQ(obs_dim=5, act_dim=2, hidden_dim=16)
    obs, act = torch.randn(7, 5), torch.randn(7, 2)
    q1, q2 = q(obs, act)
    assert q1.shape == q2.shape == (7,) and (q1 - q2).abs().max() > 0  # independent initialisations
    t1, t2 = q.target(obs, act)
    torch.testing.assert_close((t1, t2), (q1.detach(), q2.detach()))
    torch.testing.assert_close(q.q_min(obs, act), torch.minimum(q1, q2))
    assert all(not p.requires_grad for p in q.q1_target.parameters())
    assert any(k.startswith("q1_target.") for k in q.state_dict())
    before = [p.clone() for p in q.q1_target.parameters()]
    with torch.no_grad():
        for p in q.q1.parameters():
            p.add_(1.0)
    q.update_target(0.25)
    for p_old, p_new in zip(before, q.q1_target.parameters()):
        torch.testing.assert_close(p_new, p_old + 0.25)
    assert not t1.requires_grad
    with pytest.raises(ValueError, match="tau must be in"):
        q.update_target(1.5)
    with pytest.raises(ValueError, match=r"obs \(batch, 5\) and act \(batch, 2\)"):
        q(obs, torch.randn(7, 3))


def test_v_network_and_inverse_dynamics():
    torch.manual_seed(0)
    v = VNetwork(obs_dim=5, hidden_dim=16)
    assert v(torch.randn(3, 5)).shape == (3,)
    with pytest.raises(ValueError, match=r"obs \(batch, 5\)"):
        v(torch.randn(3, 4))
    inv = InverseDynamics(obs_dim=5, act_dim=2, hidden_dim=16, tanh_output=True)
    a = inv(torch.randn(3, 5) * 100, torch.randn(3, 5) * 100)
    assert a.shape == (3, 2) and a.abs().max() <= 1.0
    with pytest.raises(ValueError, match="next_obs"):
        inv(torch.randn(3, 5), torch.randn(4, 5))
