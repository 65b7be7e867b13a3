"""Vector condition encoders and the shared null path of classifier-free guidance."""

from __future__ import annotations

import pytest
import torch

from dmzoo.nn import (
    FourierScalarCondition,
    IdentityCondition,
    MLPCondition,
    ObsHistoryCondition,
    build_condition_encoder,
    build_denoiser,
)


ENCODERS = {
    "identity": (lambda null: IdentityCondition(4, null=null), (6, 4)),
    "mlp": (lambda null: MLPCondition(4, 8, hidden_dims=(16,), null=null), (6, 4)),
    "mlp_tokens": (lambda null: MLPCondition(4, 8, hidden_dims=(16,), null=null), (6, 2, 4)),
    "history_flat": (lambda null: ObsHistoryCondition(3, 2, embed_dim=8, hidden_dims=(16,), null=null), (6, 2, 3)),
    "history_tokens": (lambda null: ObsHistoryCondition(3, 2, embed_dim=8, flatten=False, null=null), (6, 2, 3)),
    "history_raw": (lambda null: ObsHistoryCondition(3, 2, null=null), (6, 2, 3)),
    "return": (lambda null: FourierScalarCondition(8, n_features=16, hidden_dims=(16,), null=null), (6,)),
}


@pytest.mark.parametrize("null", ["learned", "zeros"])
@pytest.mark.parametrize("name", list(ENCODERS))
def test_null_path_at_sampling_equals_dropout_path_at_training(name, null):
    torch.manual_seed(0)
    factory, cond_shape = ENCODERS[name]
    encoder = factory(null)
    cond = torch.randn(cond_shape)
    if null == "learned":
        with torch.no_grad():
            encoder.null_embedding.normal_()  # a trained, non-zero null vector
    full = encoder(cond)
    keep = torch.tensor([True, False, True, False, False, True])
    train = encoder(cond, keep=keep)  # condition dropout at training
    sample = encoder(cond * 3.0 + 1.0, keep=torch.zeros(6, dtype=torch.bool))  # unconditional CFG branch
    torch.testing.assert_close(train[keep], full[keep])
    torch.testing.assert_close(train[~keep], sample[~keep])
    torch.testing.assert_close(sample, encoder.null_embedding.expand_as(full))
    if null == "zeros":
        assert torch.count_nonzero(sample) == 0
        assert "null_embedding" not in encoder.state_dict()


def test_null_embedding_is_trained_and_changes_the_denoiser_output():
    torch.manual_seed(0)
    encoder = ObsHistoryCondition(3, 2, embed_dim=8, hidden_dims=(16,))
    net = build_denoiser("Chi_UNet1d", x_dim=2, cond_dim=8, model_dim=8, emb_dim=8, dim_mult=(1, 2))
    obs, x, t = torch.randn(4, 2, 3), torch.randn(4, 4, 2), torch.rand(4)
    keep = torch.tensor([True, False, True, False])
    net(x, t, encoder(obs, keep=keep)).square().sum().backward()
    assert encoder.null_embedding.grad is not None and torch.any(encoder.null_embedding.grad != 0)
    dropped = net(x, t, encoder(obs, keep=torch.zeros(4, dtype=torch.bool)))
    kept = net(x, t, encoder(obs))
    assert (dropped - kept).abs().amax(dim=(1, 2)).min() > 0


def test_obs_history_shapes_and_errors():
    flat = ObsHistoryCondition(3, 2)
    assert flat.embed_dim == 6
    obs = torch.arange(12.0).reshape(2, 2, 3)
    torch.testing.assert_close(flat(obs), obs.reshape(2, 6))  # flattening is step-major
    tokens = ObsHistoryCondition(3, 2, embed_dim=5, flatten=False)
    assert tokens(obs).shape == (2, 2, 5)
    one_step = ObsHistoryCondition(3, 1)
    assert one_step(torch.randn(4, 3)).shape == (4, 3)
    with pytest.raises(ValueError, match=r"\(batch, 2, 3\)"):
        flat(torch.randn(2, 3, 3))
    with pytest.raises(ValueError, match="obs_steps >= 1"):
        ObsHistoryCondition(3, 0)


def test_fourier_scalar_condition_separates_returns():
    torch.manual_seed(0)
    enc = FourierScalarCondition(8, n_features=16, std=1.0, hidden_dims=(16,))
    out = enc(torch.tensor([0.0, 0.5, 1.0]))
    assert out.shape == (3, 8)
    assert (out[0] - out[2]).abs().max() > 1e-4
    torch.testing.assert_close(enc(torch.tensor([[0.5]])), out[1:2])
    with pytest.raises(ValueError, match=r"\(batch,\) or \(batch, 1\)"):
        enc(torch.randn(3, 2))
    with pytest.raises(ValueError, match="even number"):
        FourierScalarCondition(8, n_features=7)
    # The frequencies are a buffer, so a checkpoint restores the same features.
    assert "freqs" in enc.state_dict()


def test_encoder_argument_errors_and_registry():
    with pytest.raises(ValueError, match=r"dropout must be in \[0, 1\)"):
        MLPCondition(4, 8, dropout=1.0)
    with pytest.raises(ValueError, match="null must be"):
        MLPCondition(4, 8, null="random")
    with pytest.raises(ValueError, match=r"\(batch, \[tokens,\] 4\)"):
        MLPCondition(4, 8)(torch.randn(2, 5))
    enc = build_condition_encoder("obs_history", obs_dim=3, obs_steps=2, embed_dim=4)
    assert isinstance(enc, ObsHistoryCondition) and enc.embed_dim == 4
    assert isinstance(build_condition_encoder("return", embed_dim=4), FourierScalarCondition)
    with pytest.raises(ValueError, match="unknown condition encoder"):
        build_condition_encoder("text")
