"""Networks: denoisers, condition encoders, classifiers / value heads, critics and inverse dynamics.

Every denoiser follows ``forward(x, t, condition=None)`` (see :mod:`dmzoo.nn.base`) and is
registered under its class name and the paper's name, so configs can say
``build_denoiser("Chi_UNet1d", x_dim=10, cond_dim=38)``.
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
