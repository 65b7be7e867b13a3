"""Networks: denoisers, condition encoders, classifiers / value heads, critics and inverse dynamics.

Every denoiser follows ``forward(x, t, condition=None)`` (see :mod:`dmzoo.nn.base`) and is
registered under its class name and the paper's name, so configs can say
``build_denoiser("Chi_UNet1d", x_dim=10, cond_dim=38)``. Common arguments: ``x_dim`` (the
last dimension of ``x``, or the whole sample size for the MLP denoisers), ``cond_dim`` (the size of
the condition embedding; 0 builds an unconditional network), ``time_embedding`` (``"sinusoidal"``,
``"fourier"`` or ``"learned_fourier"``) and ``time_scale`` (multiplies ``t`` before embedding).

==================  ======================  ===========================================================
paper name          x                       condition embedding
==================  ======================  ===========================================================
DQL_MLP             (B, D) or (B, H, d)     (B, cond_dim); tokens are flattened
LNResnet            (B, D) or (B, H, d)     (B, cond_dim); tokens are flattened
Pearce_MLP          (B, D) or (B, H, d)     (B, cond_dim); tokens are flattened
SfBC_UNet           (B, D) or (B, H, d)     (B, cond_dim); tokens are flattened
Janner_UNet1d       (B, H, x_dim), any H*   (B, cond_dim)
Chi_UNet1d          (B, H, x_dim), any H*   (B, cond_dim), FiLM
DiT1d               (B, H <= max, x_dim)    (B, cond_dim), or (B, n_cond_tokens, cond_dim) tokens
Pearce_Transformer  (B, D) or (B, H, d)     (B, n_cond_tokens, cond_dim) tokens
Chi_Transformer     (B, H <= max, x_dim)    (B, n_cond_tokens, cond_dim) tokens (time + obs memory)
==================  ======================  ===========================================================

(*) divisible by ``2 ** (len(dim_mult) - 1)``. A ``None`` condition means a zero embedding.
"""

from .base import ConditionEncoder, Denoiser, IdentityCondition
from .chi_transformer import ChiTransformer
from .classifiers import Classifier, HalfDiT1d, HalfJannerUNet1d, MLPClassifier
from .conditions import FourierScalarCondition, MLPCondition, ObsHistoryCondition
from .critics import InverseDynamics, QNetwork, TwinQ, VNetwork
from .dit import DiT1d
from .mlp_denoisers import DQLMlp, LNResnet, SfBCUNet
from .pearce import PearceMlp, PearceTransformer
from .registry import (
    CLASSIFIERS,
    CONDITION_ENCODERS,
    DENOISERS,
    Registry,
    build_classifier,
    build_condition_encoder,
    build_denoiser,
)
from .time_embedding import FourierEmbedding, SinusoidalEmbedding, build_time_embedding
from .unet1d import ChiUNet1d, JannerUNet1d
from .vision import ImageEncoder, ImageLowDimCondition, MultiViewImageCondition, MultiViewImageEncoder, ResNet18GN

__all__ = [
    "CLASSIFIERS", "CONDITION_ENCODERS", "DENOISERS",
    "ChiTransformer", "ChiUNet1d", "Classifier", "ConditionEncoder", "DQLMlp", "Denoiser", "DiT1d",
    "FourierEmbedding", "FourierScalarCondition", "HalfDiT1d", "HalfJannerUNet1d", "IdentityCondition",
    "ImageEncoder", "ImageLowDimCondition", "InverseDynamics", "JannerUNet1d", "LNResnet", "MLPClassifier",
    "MLPCondition", "MultiViewImageCondition", "MultiViewImageEncoder", "ObsHistoryCondition", "PearceMlp",
    "PearceTransformer", "QNetwork", "Registry", "ResNet18GN", "SfBCUNet", "SinusoidalEmbedding", "TwinQ",
    "VNetwork", "build_classifier", "build_condition_encoder", "build_denoiser", "build_time_embedding",
]
