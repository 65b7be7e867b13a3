"""Builds the denoiser and observation encoder of an observation-conditioned action-chunk policy.

Each denoiser family wants its condition in a different form (see :mod:`dmzoo.nn`): the U-Nets,
DiT1d and the MLPs take one flat embedding per sample, ``Chi_Transformer`` takes one token per
observation step. This module is the single place that knows the pairing, so every policy
algorithm (Diffusion Policy, DiffusionBC, ...) chooses a network by name and nothing else.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from torch import nn

from dmzoo.nn import DENOISERS, ImageLowDimCondition, ObsHistoryCondition, build_denoiser

# denoiser name -> how it consumes the sample and the condition
_SEQUENCE_NETS = {"Chi_UNet1d", "ChiUNet1d", "Janner_UNet1d", "JannerUNet1d"}  # (B, H, A), flat condition
_HORIZON_NETS = {"DiT1d"}  # (B, H <= max_horizon, A), flat condition
_TOKEN_NETS = {"Chi_Transformer", "ChiTransformer"}  # (B, H, A), one condition token per obs step
_FLAT_NETS = {"Pearce_MLP", "PearceMlp", "DQL_MLP", "DQLMlp", "LNResnet", "SfBC_UNet", "SfBCUNet"}  # x flattened
SUPPORTED_NETWORKS = sorted(_SEQUENCE_NETS | _HORIZON_NETS | _TOKEN_NETS | _FLAT_NETS)


def unet_divisor(params: Mapping[str, Any]) -> int:
    """The factor a U-Net's horizon must be divisible by (``2 ** (levels - 1)``)."""
    return 2 ** (len(params.get("dim_mult", (1, 2, 4))) - 1)


def build_policy_networks(network: str, network_params: Mapping[str, Any], *, action_dim: int, horizon: int,
                          obs_dim: int, obs_steps: int, obs_type: str = "low_dim",
                          obs_encoder_params: Mapping[str, Any] | None = None) -> tuple[nn.Module, nn.Module]:
    """``(denoiser, condition_encoder)`` for predicting ``(B, horizon, action_dim)`` from ``obs_steps`` observations.

    ``obs_type="low_dim"``: observations ``(B, obs_steps, obs_dim)``, encoded by
    :class:`~dmzoo.nn.ObsHistoryCondition` (``obs_encoder_params`` may set ``embed_dim``,
    ``hidden_dims``, ``dropout``). ``obs_type="image"``: a dict ``{"image": (B, To, 1, 3, h, w),
    "lowdim": (B, To, obs_dim)}`` encoded by :class:`~dmzoo.nn.ImageLowDimCondition`.
    Raises ``ValueError`` when the network does not fit the shapes (a U-Net horizon not divisible
    by its down-sampling factor, a transformer with image tokens, an unknown name).
    """
    enc = dict(obs_encoder_params or {})
    # Without condition dropout the learned null embedding would never get a gradient, which DDP
    # reports as an unused parameter; a fixed zero null is equivalent there.
    enc.setdefault("null", "learned" if float(enc.get("dropout", 0.0)) > 0 else "zeros")
    params = dict(network_params)
    if network not in SUPPORTED_NETWORKS:
        raise ValueError(f"network {network!r} is not a policy denoiser; choose one of {SUPPORTED_NETWORKS} "
                         f"(registered denoisers: {DENOISERS.names()})")
    for reserved in ("x_dim", "cond_dim", "max_horizon", "n_cond_tokens"):
        if reserved in params:
            raise ValueError(f"network_params must not set {reserved!r}: it follows from the task's shapes")
    if obs_type not in ("low_dim", "image"):
        raise ValueError(f"obs_type must be 'low_dim' or 'image', got {obs_type!r}")
    tokens = network in _TOKEN_NETS

    if obs_type == "image":
        if tokens:
            raise ValueError(f"network {network!r} takes per-step observation tokens; image observations give one "
                             "flat embedding: use Chi_UNet1d or DiT1d")
        encoder: nn.Module = ImageLowDimCondition(n_views=int(enc.pop("n_views", 1)), lowdim_dim=obs_dim,
                                                  obs_steps=obs_steps, **enc)
    else:
        encoder = ObsHistoryCondition(obs_dim, obs_steps, flatten=not tokens, **enc)
    cond_dim = int(encoder.embed_dim)

    if network in _SEQUENCE_NETS:
        div = unet_divisor(params)
        if horizon % div:
            raise ValueError(f"{network} with dim_mult={list(params.get('dim_mult', (1, 2, 4)))} needs a horizon "
                             f"divisible by {div}, got horizon={horizon}")
        denoiser = build_denoiser(network, x_dim=action_dim, cond_dim=cond_dim, **params)
    elif network in _HORIZON_NETS:
        denoiser = build_denoiser(network, x_dim=action_dim, max_horizon=horizon, cond_dim=cond_dim, **params)
    elif tokens:
        denoiser = build_denoiser(network, x_dim=action_dim, max_horizon=horizon, cond_dim=cond_dim,
                                  n_cond_tokens=obs_steps, **params)
    else:
        denoiser = build_denoiser(network, x_dim=horizon * action_dim, cond_dim=cond_dim, **params)
    return denoiser, encoder
