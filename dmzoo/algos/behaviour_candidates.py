"""Shared base of IDQL and SfBC: a behaviour diffusion model, an in-sample IQL critic, candidate selection.

Both algorithms train the same two pieces side by side - a state-conditioned VP diffusion over one
action that only clones the data (it never sees Q), and IQL's expectile critic
(:mod:`dmzoo.algos.iql_critic`, optionally pretrained) - and act by drawing ``candidates`` actions
per state from the EMA behaviour model and choosing among them by the critic. They differ only in
that choice, which is all a subclass writes (:meth:`sample_actions` with its own sampling options,
and :meth:`check_sampling`).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

import torch
from torch import nn

from .iql_critic import IQLCriticMixin
from .offline_rl import DIFFUSION_DEFAULTS, OfflineRLPolicy, build_action_diffusion, frozen_copy, polyak_update
from .options import merged_options


class BehaviourCandidatesPolicy(IQLCriticMixin, OfflineRLPolicy):
    """Behaviour diffusion + IQL critic; subclasses choose among behaviour candidates.

    Args (beyond :class:`~dmzoo.algos.offline_rl.OfflineRLPolicy`'s):
        network / network_params: the behaviour model's denoiser (``default_network`` if unset).
        diffusion: VP options (continuous time by default, so any step count samples).
        critic / iql_tau / tau: the IQL critic's widths, expectile and target Polyak rate.
        pretrained_critic / freeze_critic: start from a pretrained IQL critic (export folder or zoo
            name); ``freeze_critic`` defaults to "frozen iff pretrained".
        ema_decay / ema_every / ema_start: the EMA behaviour model (a copy during warm-up).
    """

    def __init__(self, obs_dim: int, action_dim: int, network: str | None = None,
                 network_params: Mapping[str, Any] | None = None, diffusion: Mapping[str, Any] | None = None,
                 critic: Mapping[str, Any] | None = None, iql_tau: float = 0.7, tau: float = 0.005,
                 ema_decay: float = 0.995, ema_every: int = 1, ema_start: int = 1000, discount: float = 0.99,
                 optimizer: Mapping[str, Any] | None = None, sampling: Mapping[str, Any] | None = None,
                 seed: int = 0, pretrained_critic: str | None = None, freeze_critic: bool | None = None) -> None:
        super().__init__(obs_dim, action_dim, discount=discount, optimizer=optimizer, sampling=sampling, seed=seed)
        self.check_sampling(self.sampling_defaults)
        if not 0.0 <= ema_decay <= 1.0 or ema_every < 1 or ema_start < 0:
            raise ValueError(f"need ema_decay in [0, 1], ema_every >= 1 and ema_start >= 0, got {ema_decay}, "
                             f"{ema_every} and {ema_start}")
        self.network = network or self.default_network
        self.network_params = dict(network_params or {})
        self.diffusion_params = merged_options({**DIFFUSION_DEFAULTS, "discrete_steps": None}, diffusion, "diffusion")
        self.ema_decay, self.ema_every, self.ema_start = float(ema_decay), int(ema_every), int(ema_start)

        self.actor = build_action_diffusion(self.network, self.network_params, obs_dim, action_dim,
                                            self.diffusion_params)
        self.actor_ema = frozen_copy(self.actor)
        self.init_iql_critic(critic, iql_tau, tau, pretrained_critic, freeze_critic)
        self.save_hyperparameters(self.config_params())

    default_network = "LNResnet"

    def check_sampling(self, sampling: Mapping[str, Any]) -> None:
        """Raise ``ValueError`` for sampling options the subclass's selection rule does not know."""

    def config_params(self) -> dict[str, Any]:
        return {**super().config_params(), "network": self.network, "network_params": dict(self.network_params),
                "diffusion": dict(self.diffusion_params), **self.iql_config(), "ema_decay": self.ema_decay,
                "ema_every": self.ema_every, "ema_start": self.ema_start}

    def optimizer_groups(self) -> dict[str, Iterable[nn.Parameter]]:
        return {**self.iql_optimizer_groups(), "actor": list(self.actor.parameters())}

    # ------------------------------------------------------------------ training
    def update(self, batch: Mapping[str, torch.Tensor], generator: torch.Generator) -> dict[str, torch.Tensor]:
        opt, groups = self.optimizer_by_name(), self.optimizer_groups()
        obs_n, next_obs_n = self.normalize_obs(batch["obs"]), self.normalize_obs(batch["next_obs"])
        action = batch["action"].float()
        logs = self.iql_update(opt, groups, obs_n, action, batch["reward"].reshape(-1),
                               batch["terminal"].reshape(-1), next_obs_n)
        bc_loss = self.actor.loss(action, condition=obs_n, generator=generator)
        self.step_optimizer(opt["actor"], bc_loss, groups["actor"])
        self.update_slow_copies()
        return {**logs, "bc_loss": bc_loss.detach()}

    def update_slow_copies(self) -> None:
        """Target twin every iteration; EMA behaviour model every ``ema_every`` (a copy during warm-up)."""
        self.update_critic_targets()
        n = int(self.updates) + 1
        if n % self.ema_every == 0:
            polyak_update(self.actor_ema, self.actor, 1.0 if n < self.ema_start else 1.0 - self.ema_decay)

    # ------------------------------------------------------------------ inference
    def draw_candidates(self, obs: torch.Tensor, generator: torch.Generator | None, solver: str, steps: int,
                        temperature: float, candidates: int) -> tuple[torch.Tensor, torch.Tensor]:
        """``(normalised states repeated per candidate (B*N, S), candidate actions (B*N, A))``."""
        if candidates < 1:
            raise ValueError(f"candidates must be >= 1, got {candidates}")
        n = int(candidates)
        rep = self.normalize_obs(obs).repeat_interleave(n, dim=0)
        prior = torch.zeros(rep.shape[0], self.action_dim, device=obs.device)
        acts = self.actor_ema.sample(prior, solver=solver, steps=int(steps), condition=rep,
                                     temperature=float(temperature), generator=generator).x.clamp(-1.0, 1.0)
        return rep, acts
