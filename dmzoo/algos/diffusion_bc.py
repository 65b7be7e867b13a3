"""DiffusionBC (Pearce et al., 2023): an observation-to-action diffusion policy with Diffusion-X sampling.

It predicts the actions of a short window (horizon 2 with 2 observation steps in the paper) and
executes one; after the regular denoising steps, Diffusion-X keeps denoising at the last level
for 8 extra steps, which pulls samples towards high-likelihood actions (fewer out-of-distribution
actions). Defaults follow the paper's table: ``Pearce_MLP`` (or ``DiT1d``), DDPM with 50 steps,
learning rate 1e-3 (5e-4 for DiT1d), batch 512. The machinery is
:class:`~dmzoo.algos.base.ActionChunkPolicy`.
"""

from __future__ import annotations

from typing import Any

from .base import ActionChunkPolicy
from .registry import register_algorithm


@register_algorithm("dbc")
class DiffusionBC(ActionChunkPolicy):
    """DiffusionBC; see :class:`~dmzoo.algos.base.ActionChunkPolicy` for the arguments."""

    default_network = "Pearce_MLP"
    default_sampling: dict[str, Any] = {"solver": "ddpm", "steps": 50, "diffusion_x_steps": 8}

    def __init__(self, obs_dim: int, action_dim: int, horizon: int = 2, obs_steps: int = 2, action_steps: int = 1,
                 **options: Any) -> None:
        # ``options`` are forwarded to ActionChunkPolicy, whose signature rejects misspelt names.
        super().__init__(obs_dim, action_dim, horizon=horizon, obs_steps=obs_steps, action_steps=action_steps,
                         **options)
