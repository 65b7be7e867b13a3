"""Selecting from Behaviour Candidates (SfBC; Chen et al. 2023): a diffusion behaviour model, an in-sample
critic, and action selection among behaviour samples.

* **Behaviour model.** A continuous-time VP diffusion over one action conditioned on the state,
  with SfBC's score network (``SfBC_UNet``: an MLP U-Net with Gaussian Fourier time features). It is
  plain behaviour cloning: it never sees Q.
* **Critic.** In-sample, i.e. trained on dataset actions only. SfBC's own critic is "implicit
  in-sample planning": Q regresses episode-wise targets ``R_n = r_n + gamma max(R_{n+1}, V(s_{n+1}))``
  with ``V`` a softmax-weighted mean of Q over behaviour samples, recomputed for the whole dataset
  between a few critic fits. That needs trajectory order and a sampling pass over every state per
  round; here the critic is **IQL's expectile critic instead** (:mod:`dmzoo.algos.iql_critic`), the
  same in-sample principle (no out-of-data action is ever queried) learnt from transition batches
  in one run, and loadable pretrained (``pretrained_critic``).
* **Selection.** Per state, ``candidates`` actions are drawn from the EMA behaviour model and scored
  by ``min(Q1', Q2')``; ``selection="softmax"`` (default, the SfBC paper's rule) draws one with
  probability ``softmax(alpha Q)``, ``"argmax"`` keeps the best one (the CleanDiffuser pipeline's
  evaluation). On the generated Hopper medium-replay data after 4000 iterations the soft rule
  scored higher (docs/results_sfbc_qgpo.md): a hard argmax over 50 candidates exploits the young
  critic's errors.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

import torch
from torch import nn

from .iql_critic import IQLCriticMixin
from .offline_rl import DIFFUSION_DEFAULTS, OfflineRLPolicy, build_action_diffusion, frozen_copy, polyak_update
from .options import merged_options, pick_rows, sample_index
from .registry import register_algorithm

SELECTIONS = ("argmax", "softmax")


def select_by_q(candidates: torch.Tensor, q: torch.Tensor, selection: str, alpha: float,
                generator: torch.Generator | None = None) -> torch.Tensor:
    """One row of ``candidates (B, N, A)`` per state, scored by ``q (B, N)``: the best one (``argmax``) or
    one drawn with probability ``softmax(alpha q)`` (``softmax``)."""
    if selection == "argmax":
        idx = q.argmax(dim=1)
    elif selection == "softmax":
        idx = sample_index(torch.softmax(float(alpha) * q, dim=1), generator)
    else:
        raise ValueError(f"selection must be one of {SELECTIONS}, got {selection!r}")
    return pick_rows(candidates, idx)


@register_algorithm("sfbc")
class SfBC(IQLCriticMixin, OfflineRLPolicy):
    """SfBC; see the module docstring.

    Args (beyond :class:`~dmzoo.algos.offline_rl.OfflineRLPolicy`'s):
        network / network_params: the behaviour model's denoiser (``SfBC_UNet``).
        diffusion: VP options (continuous time by default, so any step count samples).
        critic / iql_tau / tau: the IQL critic's widths, expectile and target Polyak rate.
        pretrained_critic / freeze_critic: start from a pretrained IQL critic (export folder or zoo
            name); ``freeze_critic`` defaults to "frozen iff pretrained".
        ema_decay / ema_every / ema_start: the EMA behaviour model (a copy during warm-up).
        sampling: ``solver``, ``steps``, ``temperature``, ``candidates``, ``selection``, ``alpha``.
    """

    default_network = "SfBC_UNet"
    default_sampling: dict[str, Any] = {"solver": "ddpm", "steps": 5, "temperature": 0.5, "candidates": 50,
                                        "selection": "softmax", "alpha": 20.0}

    def __init__(self, obs_dim: int, action_dim: int, network: str | None = None,
                 network_params: Mapping[str, Any] | None = None, diffusion: Mapping[str, Any] | None = None,
                 critic: Mapping[str, Any] | None = None, iql_tau: float = 0.7, tau: float = 0.005,
                 ema_decay: float = 0.995, ema_every: int = 1, ema_start: int = 1000, discount: float = 0.99,
                 optimizer: Mapping[str, Any] | None = None, sampling: Mapping[str, Any] | None = None,
                 seed: int = 0, pretrained_critic: str | None = None, freeze_critic: bool | None = None) -> None:
        super().__init__(obs_dim, action_dim, discount=discount, optimizer=optimizer, sampling=sampling, seed=seed)
        if self.sampling_defaults["selection"] not in SELECTIONS:
            raise ValueError(f"sampling.selection must be one of {SELECTIONS}, got "
                             f"{self.sampling_defaults['selection']!r}")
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
    def sample_actions(self, obs: torch.Tensor, generator: torch.Generator | None = None, *, solver: str,
                       steps: int, temperature: float, candidates: int, selection: str,
                       alpha: float) -> torch.Tensor:
        if candidates < 1:
            raise ValueError(f"candidates must be >= 1, got {candidates}")
        b, n = obs.shape[0], int(candidates)
        rep = self.normalize_obs(obs).repeat_interleave(n, dim=0)
        prior = torch.zeros(b * n, self.action_dim, device=obs.device)
        acts = self.actor_ema.sample(prior, solver=solver, steps=int(steps), condition=rep,
                                     temperature=float(temperature), generator=generator).x.clamp(-1.0, 1.0)
        q = self.critic.target_min(rep, acts).reshape(b, n)
        return select_by_q(acts.reshape(b, n, self.action_dim), q, selection, alpha, generator)
