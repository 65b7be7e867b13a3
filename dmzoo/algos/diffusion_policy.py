"""Diffusion Policy (Chi et al., 2023): closed-loop action chunking with a U-Net or transformer denoiser.

The policy sees the last ``To`` observations, predicts ``H`` actions and executes ``Ta`` of them
before re-planning. Defaults follow the paper's imitation-learning table (CleanDiffuser, Table
"Hyperparameters for DiffusionPolicy and DiffusionBC"): ``Chi_UNet1d``, horizon 16, 2 observation
steps, 8 action steps, DDPM, learning rate 1e-4, 5 sampling steps on PushT. ``Chi_Transformer``
and ``DiT1d`` are selected with ``network=`` (horizon 10 in the paper), images with
``obs_type="image"``. Everything else is :class:`~dmzoo.algos.base.ActionChunkPolicy`.
"""

from __future__ import annotations

from typing import Any

from .base import ActionChunkPolicy
from .registry import register_algorithm


@register_algorithm("dp")
class DiffusionPolicy(ActionChunkPolicy):
    """Diffusion Policy; see :class:`~dmzoo.algos.base.ActionChunkPolicy` for the arguments."""

    default_network = "Chi_UNet1d"
    default_sampling: dict[str, Any] = {"solver": "ddpm", "steps": 5}

    def __init__(self, obs_dim: int, action_dim: int, horizon: int = 16, obs_steps: int = 2, action_steps: int = 8,
                 **options: Any) -> None:
        # ``options`` are forwarded to ActionChunkPolicy, whose signature rejects misspelt names.
        super().__init__(obs_dim, action_dim, horizon=horizon, obs_steps=obs_steps, action_steps=action_steps,
                         **options)
