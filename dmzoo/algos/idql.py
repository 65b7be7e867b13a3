"""Implicit Diffusion Q-Learning (Hansen-Estruch et al. 2023): a behaviour diffusion policy + an IQL critic.

The actor is a plain behaviour-cloning diffusion model (``LNResnet``); it never sees Q. The
critic is IQL's (:mod:`dmzoo.algos.iql_critic`: expectile V, Q regressing ``r + gamma V(s')``,
Polyak target twin), trained alongside or loaded pretrained (``pretrained_critic``, frozen unless
``freeze_critic=False``).

Inference draws ``candidates`` actions per state from the (EMA) behaviour policy and re-weights
them by the advantage ``A = min(Q1', Q2')(s, a) - V(s)``: ``weight="expectile"`` uses
``|tau - 1(A < 0)|`` (the implicit policy of the expectile critic), ``weight="softmax"`` uses
``exp(beta A)``. ``selection="sample"`` draws one candidate with probability proportional to its
weight (IDQL); ``"argmax"`` takes the highest-weighted one (ties broken by the larger advantage).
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

WEIGHTS = ("expectile", "softmax")
SELECTIONS = ("sample", "argmax")


def candidate_weights(adv: torch.Tensor, weight: str, iql_tau: float, beta: float) -> torch.Tensor:
    """IDQL's unnormalised candidate weights from advantages ``(B, N)``."""
    if weight == "expectile":
        return torch.where(adv < 0, 1.0 - iql_tau, iql_tau).to(adv.dtype)
    if weight == "softmax":
        # shifted by the row maximum: same normalised weights, no overflow
        return torch.exp(beta * (adv - adv.max(dim=1, keepdim=True).values))
    raise ValueError(f"weight must be one of {WEIGHTS}, got {weight!r}")


def select_candidates(candidates: torch.Tensor, weights: torch.Tensor, adv: torch.Tensor, selection: str,
                      generator: torch.Generator | None = None) -> torch.Tensor:
    """One row of ``candidates (B, N, A)`` per state, chosen by ``weights (B, N)``."""
    if selection == "argmax":
        top = weights == weights.max(dim=1, keepdim=True).values
        idx = torch.where(top, adv, torch.full_like(adv, -torch.inf)).argmax(dim=1)
    elif selection == "sample":
        idx = sample_index(weights / weights.sum(dim=1, keepdim=True), generator)
    else:
        raise ValueError(f"selection must be one of {SELECTIONS}, got {selection!r}")
    return pick_rows(candidates, idx)


@register_algorithm("idql")
class IDQL(IQLCriticMixin, OfflineRLPolicy):
    """IDQL; see the module docstring.

    Args (beyond :class:`~dmzoo.algos.offline_rl.OfflineRLPolicy`'s):
        network / network_params: the behaviour policy's denoiser (``LNResnet``).
        diffusion: VP options (continuous time by default, so any step count samples).
        critic: width options of the twin Q and V networks.
        iql_tau: the expectile of the value fit (0.7 for locomotion).
        tau: Polyak rate of the target twin.
        ema_decay / ema_every / ema_start: the EMA behaviour policy.
        pretrained_critic / freeze_critic: start from a pretrained IQL critic (export folder or zoo
            name); ``freeze_critic`` defaults to "frozen iff pretrained".
        sampling: ``solver``, ``steps``, ``temperature``, ``candidates``, ``weight``, ``beta``
            (softmax inverse temperature), ``selection``.
    """

    default_network = "LNResnet"
    default_sampling: dict[str, Any] = {"solver": "ddpm", "steps": 5, "temperature": 0.5, "candidates": 256,
                                        "weight": "expectile", "beta": 10.0, "selection": "sample"}

    def __init__(self, obs_dim: int, action_dim: int, network: str | None = None,
                 network_params: Mapping[str, Any] | None = None, diffusion: Mapping[str, Any] | None = None,
                 critic: Mapping[str, Any] | None = None, iql_tau: float = 0.7, tau: float = 0.005,
                 ema_decay: float = 0.995, ema_every: int = 1, ema_start: int = 1000, discount: float = 0.99,
                 optimizer: Mapping[str, Any] | None = None, sampling: Mapping[str, Any] | None = None,
                 seed: int = 0, pretrained_critic: str | None = None, freeze_critic: bool | None = None) -> None:
        super().__init__(obs_dim, action_dim, discount=discount, optimizer=optimizer, sampling=sampling, seed=seed)
        s = self.sampling_defaults
        if s["weight"] not in WEIGHTS or s["selection"] not in SELECTIONS:
            raise ValueError(f"sampling.weight must be one of {WEIGHTS} and sampling.selection one of "
                             f"{SELECTIONS}, got {s['weight']!r} and {s['selection']!r}")
        if ema_every < 1 or ema_start < 0:
            raise ValueError(f"ema_every must be >= 1 and ema_start >= 0, got {ema_every} and {ema_start}")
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
        reward, done = batch["reward"].reshape(-1), batch["terminal"].reshape(-1)

        logs = self.iql_update(opt, groups, obs_n, action, reward, done, next_obs_n)

        bc_loss = self.actor.loss(action, condition=obs_n, generator=generator)
        self.step_optimizer(opt["actor"], bc_loss, groups["actor"])

        self.update_slow_copies()
        return {**logs, "bc_loss": bc_loss.detach()}

    def update_slow_copies(self) -> None:
        """Target twin every iteration; EMA actor every ``ema_every`` (a copy during warm-up)."""
        self.update_critic_targets()
        n = int(self.updates) + 1
        if n % self.ema_every == 0:
            polyak_update(self.actor_ema, self.actor, 1.0 if n < self.ema_start else 1.0 - self.ema_decay)

    # ------------------------------------------------------------------ inference
    def sample_actions(self, obs: torch.Tensor, generator: torch.Generator | None = None, *, solver: str,
                       steps: int, temperature: float, candidates: int, weight: str, beta: float,
                       selection: str) -> torch.Tensor:
        if candidates < 1:
            raise ValueError(f"candidates must be >= 1, got {candidates}")
        b, n = obs.shape[0], int(candidates)
        rep = self.normalize_obs(obs).repeat_interleave(n, dim=0)
        prior = torch.zeros(b * n, self.action_dim, device=obs.device)
        acts = self.actor_ema.sample(prior, solver=solver, steps=int(steps), condition=rep,
                                     temperature=float(temperature), generator=generator).x.clamp(-1.0, 1.0)
        adv = self.advantages(rep, acts).reshape(b, n)
        w = candidate_weights(adv, weight, self.iql_tau, float(beta))
        return select_candidates(acts.reshape(b, n, self.action_dim), w, adv, selection, generator)
