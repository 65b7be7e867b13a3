"""Diffusion Q-Learning (Wang et al. 2023): a DDPM actor trained by ``score loss - alpha * Q``.

Per batch (one gradient iteration):

1. **Critic.** The EMA actor samples ``a' ~ pi_ema(. | s')`` (no gradients); the TD target is
   ``r + gamma (1 - d) min(Q1', Q2')(s', a')`` with the target twin; both online Qs regress it.
2. **Actor.** ``loss = L_score(a | s) - alpha * mean Q(s, a_pi)`` with ``a_pi`` sampled from the
   online actor *with gradients through every solver step* and ``alpha = eta / mean |Q(s, a_pi)|``
   (a number, not differentiated), which makes ``eta`` independent of the reward scale.
3. **Slow copies.** The target twin follows the critic by Polyak averaging (``tau``); the EMA
   actor follows the actor every ``ema_every`` iterations after ``ema_start`` (a plain copy before).

Inference draws ``candidates`` actions per state from the EMA actor and keeps the one with the
highest ``min(Q1, Q2)`` (``selection="argmax"``) or samples one by ``softmax(Q)``
(``selection="softmax"``, the original implementation's choice).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from dmzoo.nn import TwinQ

from .offline_rl import (CRITIC_DEFAULTS, DIFFUSION_DEFAULTS, OfflineRLPolicy, build_action_diffusion, frozen_copy,
                         polyak_update)
from .options import merged_options, pick_rows, sample_index
from .registry import register_algorithm

SELECTIONS = ("argmax", "softmax")


def pick_by_q(candidates: torch.Tensor, q: torch.Tensor, selection: str,
              generator: torch.Generator | None = None) -> torch.Tensor:
    """One action per row from ``candidates (B, N, A)`` scored by ``q (B, N)``."""
    if selection == "argmax":
        idx = q.argmax(dim=1)
    elif selection == "softmax":
        idx = sample_index(F.softmax(q, dim=1), generator)
    else:
        raise ValueError(f"selection must be one of {SELECTIONS}, got {selection!r}")
    return pick_rows(candidates, idx)


@register_algorithm("dql")
class DQL(OfflineRLPolicy):
    """Diffusion Q-Learning; see the module docstring.

    Args (beyond :class:`~dmzoo.algos.offline_rl.OfflineRLPolicy`'s):
        network / network_params: the actor's denoiser (``DQL_MLP``: 3 x 256 Mish layers).
        diffusion: VP options of the actor (``schedule``, ``discrete_steps`` = 5, ``prediction``).
        critic: twin-Q width options (``hidden_dim``, ``n_layers``, ``act``, ``layer_norm``).
        eta: the Q-loss weight before normalisation by ``mean |Q|``.
        tau: Polyak rate of the target twin.
        ema_decay / ema_every / ema_start: the EMA actor's decay, period and warm-up (iterations).
        train_sampling: ``solver`` and ``steps`` of the samples used in training (actor and target).
        sampling: inference defaults: ``solver``, ``steps``, ``temperature``, ``candidates``, ``selection``.
    """

    default_network = "DQL_MLP"
    default_diffusion: dict[str, Any] = {}
    default_sampling: dict[str, Any] = {"solver": "ddpm", "steps": 5, "temperature": 0.5, "candidates": 50,
                                        "selection": "argmax"}
    default_train_sampling: dict[str, Any] = {"solver": "ddpm", "steps": 5}

    def __init__(self, obs_dim: int, action_dim: int, network: str | None = None,
                 network_params: Mapping[str, Any] | None = None, diffusion: Mapping[str, Any] | None = None,
                 critic: Mapping[str, Any] | None = None, eta: float = 1.0, tau: float = 0.005,
                 ema_decay: float = 0.995, ema_every: int = 5, ema_start: int = 1000,
                 train_sampling: Mapping[str, Any] | None = None, discount: float = 0.99,
                 optimizer: Mapping[str, Any] | None = None, sampling: Mapping[str, Any] | None = None,
                 seed: int = 0) -> None:
        super().__init__(obs_dim, action_dim, discount=discount, optimizer=optimizer, sampling=sampling, seed=seed)
        if self.sampling_defaults["selection"] not in SELECTIONS:
            raise ValueError(f"sampling.selection must be one of {SELECTIONS}, got "
                             f"{self.sampling_defaults['selection']!r}")
        if not 0.0 <= tau <= 1.0 or not 0.0 <= ema_decay <= 1.0:
            raise ValueError(f"tau and ema_decay must be in [0, 1], got {tau} and {ema_decay}")
        if ema_every < 1 or ema_start < 0:
            raise ValueError(f"ema_every must be >= 1 and ema_start >= 0, got {ema_every} and {ema_start}")
        self.network = network or self.default_network
        self.network_params = dict(network_params or {})
        self.diffusion_params = merged_options({**DIFFUSION_DEFAULTS, **self.default_diffusion}, diffusion,
                                               "diffusion")
        self.critic_params = merged_options(CRITIC_DEFAULTS, critic, "critic")
        self.train_sampling = merged_options(self.default_train_sampling, train_sampling, "train_sampling")
        self.eta, self.tau = float(eta), float(tau)
        self.ema_decay, self.ema_every, self.ema_start = float(ema_decay), int(ema_every), int(ema_start)
        self.save_hyperparameters(self.config_params())

        self.actor = build_action_diffusion(self.network, self.network_params, obs_dim, action_dim,
                                            self.diffusion_params)
        self.actor_ema = frozen_copy(self.actor)
        self.critic = TwinQ(obs_dim, action_dim, **self.critic_params)

    def config_params(self) -> dict[str, Any]:
        return {**super().config_params(), "network": self.network, "network_params": dict(self.network_params),
                "diffusion": dict(self.diffusion_params), "critic": dict(self.critic_params), "eta": self.eta,
                "tau": self.tau, "ema_decay": self.ema_decay, "ema_every": self.ema_every,
                "ema_start": self.ema_start, "train_sampling": dict(self.train_sampling)}

    def optimizer_groups(self) -> dict[str, Iterable[nn.Parameter]]:
        # TwinQ's target copies are frozen, so only the online networks are optimised
        return {"critic": [p for p in self.critic.parameters() if p.requires_grad],
                "actor": list(self.actor.parameters())}

    # ------------------------------------------------------------------ training pieces
    def sample_from(self, model: nn.Module, obs_n: torch.Tensor, generator: torch.Generator | None,
                    solver: str, steps: int, temperature: float = 1.0, enable_grad: bool = False) -> torch.Tensor:
        """Actions for normalised observations from ``model`` (the actor or its EMA copy)."""
        prior = torch.zeros(obs_n.shape[0], self.action_dim, device=obs_n.device)
        out = model.sample(prior, solver=solver, steps=int(steps), condition=obs_n, temperature=temperature,
                           generator=generator, enable_grad=enable_grad)
        return out.x.clamp(-1.0, 1.0)

    def td_target(self, batch: Mapping[str, torch.Tensor], next_obs_n: torch.Tensor,
                  generator: torch.Generator) -> torch.Tensor:
        """``r + gamma (1 - d) min(Q1', Q2')(s', a')`` with ``a'`` from the EMA actor."""
        with torch.no_grad():
            next_action = self.sample_from(self.actor_ema, next_obs_n, generator, self.train_sampling["solver"],
                                           self.train_sampling["steps"])
            next_q = self.critic.target_min(next_obs_n, next_action)
            return batch["reward"].reshape(-1) + self.discount * (1.0 - batch["terminal"].reshape(-1)) * next_q

    def critic_loss(self, obs_n: torch.Tensor, action: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        q1, q2 = self.critic(obs_n, action)
        return F.mse_loss(q1, target) + F.mse_loss(q2, target)

    def actor_losses(self, obs_n: torch.Tensor, action: torch.Tensor,
                     generator: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
        """``(score loss, Q loss)``: the Q loss back-propagates through the whole sampling chain."""
        bc_loss = self.actor.loss(action, condition=obs_n, generator=generator)
        new_action = self.sample_from(self.actor, obs_n, generator, self.train_sampling["solver"],
                                      self.train_sampling["steps"], enable_grad=True)
        return bc_loss, self.q_loss(obs_n, new_action)

    def q_loss(self, obs_n: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """``-eta * mean Q / mean |Q|`` (``alpha = eta / mean |Q|`` is not differentiated)."""
        q = self.critic.q_min(obs_n, action)
        return -self.eta * q.mean() / q.abs().mean().detach().clamp_min(1e-6)

    def update_slow_copies(self) -> None:
        """Target twin every iteration; EMA actor every ``ema_every`` (a copy during warm-up)."""
        # TwinQ.update_target's per-tensor loop, fused (same arithmetic)
        polyak_update(self.critic.q1_target, self.critic.q1, self.tau)
        polyak_update(self.critic.q2_target, self.critic.q2, self.tau)
        n = int(self.updates) + 1  # the iteration being finished
        if n % self.ema_every == 0:
            polyak_update(self.actor_ema, self.actor, 1.0 if n < self.ema_start else 1.0 - self.ema_decay)

    def update(self, batch: Mapping[str, torch.Tensor], generator: torch.Generator) -> dict[str, torch.Tensor]:
        opt = self.optimizer_by_name()
        groups = self.optimizer_groups()
        obs_n, next_obs_n = self.normalize_obs(batch["obs"]), self.normalize_obs(batch["next_obs"])
        action = batch["action"].float()

        target = self.td_target(batch, next_obs_n, generator)
        critic_loss = self.critic_loss(obs_n, action, target)
        self.step_optimizer(opt["critic"], critic_loss, groups["critic"])

        bc_loss, q_loss = self.actor_losses(obs_n, action, generator)
        self.step_optimizer(opt["actor"], bc_loss + q_loss, groups["actor"])
        self.update_slow_copies()
        return {"critic_loss": critic_loss.detach(), "bc_loss": bc_loss.detach(), "q_loss": q_loss.detach(),
                "target_q": target.mean()}

    # ------------------------------------------------------------------ inference
    def sample_actions(self, obs: torch.Tensor, generator: torch.Generator | None = None, *, solver: str,
                       steps: int, temperature: float, candidates: int, selection: str) -> torch.Tensor:
        if candidates < 1:
            raise ValueError(f"candidates must be >= 1, got {candidates}")
        obs_n = self.normalize_obs(obs)
        rep = obs_n.repeat_interleave(int(candidates), dim=0)
        acts = self.sample_from(self.actor_ema, rep, generator, solver, steps, temperature)
        q = self.critic.q_min(rep, acts).reshape(obs.shape[0], candidates)
        return pick_by_q(acts.reshape(obs.shape[0], candidates, self.action_dim), q, selection, generator)
