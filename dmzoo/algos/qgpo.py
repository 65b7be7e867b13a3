"""Q-Guided Policy Optimisation with Contrastive Energy Prediction (QGPO; Lu et al. 2023).

The target policy is ``pi(a | s) ~ mu(a | s) exp(beta Q(s, a))``; its diffusion score at time ``t``
is the behaviour model's plus the gradient of an intermediate energy ``E_t(s, a_t)``. QGPO learns
the three pieces, here in one run (one gradient iteration per batch, each piece with its optimizer):

1. **Behaviour model** ``mu``: a continuous-time VP diffusion over one action conditioned on the
   state (``SfBC_UNet``), trained by denoising score matching on dataset actions.
2. **Fake actions.** ``K`` actions per next state ``s'`` drawn from the EMA behaviour model (no
   gradients): the behaviour's own support at ``s'``.
3. **In-support Q.** Both Qs regress ``r + gamma (1 - d) sum_j softmax_j(beta_Q Q'(s', a'_j)) Q'(s', a'_j)``
   over the fake actions (``Q'`` = the target twin's minimum): a soft maximum that never leaves the
   behaviour's support.
4. **Energy by CEP.** At ``s'``, the ``K`` fake actions are noised to one shared time ``t``
   (``a_t^j = alpha_t a'_j + sigma_t eps_j``) and the time-dependent energy model ``f(a_t, t, s)`` is
   trained with the contrastive loss
   ``L = - sum_j softmax_j(beta Q(s', a'_j)) log softmax_j(f(a_t^j, t, s'))``,
   whose optimum is ``f = E_t`` up to a per-state constant (the paper's theorem).
5. **Guided sampling.** The energy's gradient, scaled by ``guidance_scale``, is added to the
   behaviour score at every solver step (classifier guidance through
   :class:`dmzoo.diffusion.Guidance`; :class:`EnergyGuide` binds the states to the energy model).

With ``pretrained_critic`` the twin Q comes from a pretrained IQL critic (frozen by default, so
step 3 is skipped; ``freeze_critic=False`` continues it with in-support Q-learning).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from dmzoo.diffusion import Guidance
from dmzoo.nn import TwinQ
from dmzoo.nn.classifiers import MLPClassifier

from .iql_critic import load_pretrained_iql, update_twin_targets
from .offline_rl import (CRITIC_DEFAULTS, DIFFUSION_DEFAULTS, OfflineRLPolicy, build_action_diffusion, frozen_copy,
                         polyak_update)
from .options import merged_options
from .registry import register_algorithm
from .sfbc import SELECTIONS, select_by_q

ENERGY_DEFAULTS: dict[str, Any] = {"emb_dim": 64, "hidden_dims": [256, 256, 256], "act": "silu",
                                   "time_embedding": "fourier"}
FAKE_ACTION_DEFAULTS: dict[str, Any] = {"candidates": 16, "solver": "ddpm", "steps": 10, "temperature": 1.0}


def cep_loss(energy: torch.Tensor, q: torch.Tensor, beta: float) -> torch.Tensor:
    """Contrastive energy prediction over ``K`` candidates per state: the cross-entropy between the
    soft labels ``softmax(beta q)`` and ``softmax(energy)``, both ``(B, K)``; mean over states."""
    if energy.shape != q.shape or energy.dim() != 2:
        raise ValueError(f"energy and q must both be (batch, K), got {tuple(energy.shape)} and {tuple(q.shape)}")
    labels = torch.softmax(float(beta) * q, dim=1)
    return -(labels * torch.log_softmax(energy, dim=1)).sum(dim=1).mean()


def in_support_value(next_q: torch.Tensor, q_beta: float) -> torch.Tensor:
    """``sum_j softmax_j(beta_Q q_j) q_j`` per row of ``next_q (B, K)``: a soft maximum over fake actions."""
    return (torch.softmax(float(q_beta) * next_q, dim=1) * next_q).sum(dim=1)


class EnergyGuide(nn.Module):
    """The energy model as a guidance classifier: ``log_prob(a_t, t) = f(a_t, t, s)`` for fixed states ``s``.

    :class:`~dmzoo.diffusion.Guidance` calls ``log_prob(x_t, t)`` without a condition, so the
    (normalised) states of the rows being sampled are bound here.
    """

    def __init__(self, energy: nn.Module, condition: torch.Tensor) -> None:
        super().__init__()
        self.energy, self.condition = energy, condition

    def log_prob(self, x: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        return self.energy(x, t, self.condition)[:, 0]


@register_algorithm("qgpo")
class QGPO(OfflineRLPolicy):
    """QGPO; see the module docstring.

    Args (beyond :class:`~dmzoo.algos.offline_rl.OfflineRLPolicy`'s):
        network / network_params: the behaviour model's denoiser (``SfBC_UNet``).
        diffusion: VP options (continuous time by default).
        critic: twin-Q widths; q_beta: the in-support soft-max inverse temperature ``beta_Q``.
        energy: the energy model (an ``MLPClassifier``: ``emb_dim``, ``hidden_dims``, ``act``,
            ``time_embedding``); cep_beta: ``beta`` of the target policy ``mu exp(beta Q)``.
        fake_actions: ``candidates`` (K), ``solver``, ``steps``, ``temperature`` of the fake actions.
        tau: Polyak rate of the target twin; ema_decay / ema_every / ema_start: the EMA behaviour model.
        pretrained_critic / freeze_critic: the twin Q of a pretrained IQL critic; frozen unless
            ``freeze_critic=False``.
        sampling: ``solver``, ``steps``, ``temperature``, ``guidance_scale``, and ``candidates`` /
            ``selection`` / ``alpha`` (more than one guided sample per state, picked by Q).
    """

    default_network = "SfBC_UNet"
    default_sampling: dict[str, Any] = {"solver": "dpmsolver++2m", "steps": 15, "temperature": 1.0,
                                        "guidance_scale": 1.0, "candidates": 1, "selection": "argmax",
                                        "alpha": 20.0}

    def __init__(self, obs_dim: int, action_dim: int, network: str | None = None,
                 network_params: Mapping[str, Any] | None = None, diffusion: Mapping[str, Any] | None = None,
                 critic: Mapping[str, Any] | None = None, energy: Mapping[str, Any] | None = None,
                 q_beta: float = 1.0, cep_beta: float = 3.0, fake_actions: Mapping[str, Any] | None = None,
                 tau: float = 0.005, ema_decay: float = 0.995, ema_every: int = 1, ema_start: int = 1000,
                 discount: float = 0.99, optimizer: Mapping[str, Any] | None = None,
                 sampling: Mapping[str, Any] | None = None, seed: int = 0, pretrained_critic: str | None = None,
                 freeze_critic: bool | None = None) -> None:
        super().__init__(obs_dim, action_dim, discount=discount, optimizer=optimizer, sampling=sampling, seed=seed)
        if self.sampling_defaults["selection"] not in SELECTIONS:
            raise ValueError(f"sampling.selection must be one of {SELECTIONS}, got "
                             f"{self.sampling_defaults['selection']!r}")
        if not 0.0 <= tau <= 1.0 or not 0.0 <= ema_decay <= 1.0 or ema_every < 1 or ema_start < 0:
            raise ValueError(f"need tau, ema_decay in [0, 1], ema_every >= 1, ema_start >= 0; got {tau}, "
                             f"{ema_decay}, {ema_every}, {ema_start}")
        if freeze_critic is not None and not isinstance(freeze_critic, bool):
            raise ValueError(f"freeze_critic must be true, false or null, got {freeze_critic!r}")
        self.network = network or self.default_network
        self.network_params = dict(network_params or {})
        self.diffusion_params = merged_options({**DIFFUSION_DEFAULTS, "discrete_steps": None}, diffusion, "diffusion")
        self.critic_params = merged_options(CRITIC_DEFAULTS, critic, "critic")
        self.energy_params = merged_options(ENERGY_DEFAULTS, energy, "energy")
        self.energy_params["hidden_dims"] = list(self.energy_params["hidden_dims"])
        self.fake_actions = merged_options(FAKE_ACTION_DEFAULTS, fake_actions, "fake_actions")
        if int(self.fake_actions["candidates"]) < 2:
            raise ValueError(f"fake_actions.candidates must be >= 2 (CEP contrasts them), got "
                             f"{self.fake_actions['candidates']}")
        self.q_beta, self.cep_beta, self.tau = float(q_beta), float(cep_beta), float(tau)
        self.ema_decay, self.ema_every, self.ema_start = float(ema_decay), int(ema_every), int(ema_start)
        self.freeze_critic = bool(pretrained_critic) if freeze_critic is None else freeze_critic

        self.actor = build_action_diffusion(self.network, self.network_params, obs_dim, action_dim,
                                            self.diffusion_params)
        self.actor_ema = frozen_copy(self.actor)
        self.critic = TwinQ(obs_dim, action_dim, **self.critic_params)
        self.energy = MLPClassifier(action_dim, out_dim=1, cond_dim=obs_dim, **self.energy_params)
        self.critic_normalizer_fixed = False
        if pretrained_critic is not None:
            pre = load_pretrained_iql(pretrained_critic, obs_dim, action_dim, self.critic_params)
            self.critic.load_state_dict(pre.critic.state_dict())
            # the critic's inputs are observations normalised by its own statistics: keep them
            self.obs_normalizer.load_state_dict(pre.obs_normalizer.state_dict())
            self.critic_normalizer_fixed = True
        if self.freeze_critic:
            self.critic.requires_grad_(False)
        self.save_hyperparameters(self.config_params())

    def config_params(self) -> dict[str, Any]:
        # pretrained_critic is not stored: an export's weights already hold the critic
        return {**super().config_params(), "network": self.network, "network_params": dict(self.network_params),
                "diffusion": dict(self.diffusion_params), "critic": dict(self.critic_params),
                "energy": dict(self.energy_params), "q_beta": self.q_beta, "cep_beta": self.cep_beta,
                "fake_actions": dict(self.fake_actions), "tau": self.tau, "ema_decay": self.ema_decay,
                "ema_every": self.ema_every, "ema_start": self.ema_start, "pretrained_critic": None,
                "freeze_critic": self.freeze_critic}

    def fit_normalizers(self, datamodule: Any) -> None:
        if not self.critic_normalizer_fixed:
            super().fit_normalizers(datamodule)

    def optimizer_groups(self) -> dict[str, Iterable[nn.Parameter]]:
        critic = {} if self.freeze_critic else {"critic": [p for p in self.critic.parameters() if p.requires_grad]}
        return {**critic, "energy": list(self.energy.parameters()), "actor": list(self.actor.parameters())}

    # ------------------------------------------------------------------ training pieces
    @torch.no_grad()
    def sample_fake_actions(self, obs_n: torch.Tensor, generator: torch.Generator | None) -> torch.Tensor:
        """``K`` actions ``(B, K, A)`` per normalised state from the EMA behaviour model."""
        fa = self.fake_actions
        k = int(fa["candidates"])
        rep = obs_n.repeat_interleave(k, dim=0)
        prior = torch.zeros(rep.shape[0], self.action_dim, device=obs_n.device)
        out = self.actor_ema.sample(prior, solver=fa["solver"], steps=int(fa["steps"]), condition=rep,
                                    temperature=float(fa["temperature"]), generator=generator)
        return out.x.clamp(-1.0, 1.0).reshape(obs_n.shape[0], k, self.action_dim)

    def fake_q(self, obs_n: torch.Tensor, fake: torch.Tensor, target: bool) -> torch.Tensor:
        """``min Q`` (target twin or online) of fake actions ``(B, K, A)`` at their states: ``(B, K)``."""
        b, k, a = fake.shape
        rep, flat = obs_n.repeat_interleave(k, dim=0), fake.reshape(b * k, a)
        q = self.critic.target_min(rep, flat) if target else self.critic.q_min(rep, flat)
        return q.reshape(b, k)

    def critic_loss(self, obs_n: torch.Tensor, action: torch.Tensor, reward: torch.Tensor, done: torch.Tensor,
                    next_obs_n: torch.Tensor, next_fake: torch.Tensor) -> torch.Tensor:
        """In-support TD: both Qs regress ``r + gamma (1 - d) softmax-mean_j Q'(s', a'_j)``."""
        with torch.no_grad():
            value = in_support_value(self.fake_q(next_obs_n, next_fake, target=True), self.q_beta)
            td = reward + self.discount * (1.0 - done) * value
        q1, q2 = self.critic(obs_n, action)
        return F.mse_loss(q1, td) + F.mse_loss(q2, td)

    def energy_loss(self, obs_n: torch.Tensor, fake: torch.Tensor, generator: torch.Generator | None) -> torch.Tensor:
        """CEP on the fake actions ``(B, K, A)`` at states ``obs_n``, labels from the online critic."""
        b, k, a = fake.shape
        with torch.no_grad():
            q = self.fake_q(obs_n, fake, target=False)
        xt, t_in, _ = self.actor.noised(fake, generator)
        f = self.energy(xt.reshape(b * k, a), t_in.repeat_interleave(k), obs_n.repeat_interleave(k, dim=0))
        return cep_loss(f.reshape(b, k), q, self.cep_beta)

    def update(self, batch: Mapping[str, torch.Tensor], generator: torch.Generator) -> dict[str, torch.Tensor]:
        opt, groups = self.optimizer_by_name(), self.optimizer_groups()
        obs_n, next_obs_n = self.normalize_obs(batch["obs"]), self.normalize_obs(batch["next_obs"])
        action = batch["action"].float()
        logs: dict[str, torch.Tensor] = {}

        next_fake = self.sample_fake_actions(next_obs_n, generator)
        if not self.freeze_critic:
            critic_loss = self.critic_loss(obs_n, action, batch["reward"].reshape(-1),
                                           batch["terminal"].reshape(-1), next_obs_n, next_fake)
            self.step_optimizer(opt["critic"], critic_loss, groups["critic"])
            logs["critic_loss"] = critic_loss.detach()
        # the fake actions at s' serve the energy too (the reference implementation's choice)
        energy_loss = self.energy_loss(next_obs_n, next_fake, generator)
        self.step_optimizer(opt["energy"], energy_loss, groups["energy"])

        bc_loss = self.actor.loss(action, condition=obs_n, generator=generator)
        self.step_optimizer(opt["actor"], bc_loss, groups["actor"])
        self.update_slow_copies()
        return {**logs, "energy_loss": energy_loss.detach(), "bc_loss": bc_loss.detach()}

    def update_slow_copies(self) -> None:
        """Target twin every iteration (unless frozen); EMA behaviour model every ``ema_every``."""
        if not self.freeze_critic:
            update_twin_targets(self.critic, self.tau)
        n = int(self.updates) + 1
        if n % self.ema_every == 0:
            polyak_update(self.actor_ema, self.actor, 1.0 if n < self.ema_start else 1.0 - self.ema_decay)

    # ------------------------------------------------------------------ inference
    def sample_guided(self, obs_n: torch.Tensor, generator: torch.Generator | None, solver: str, steps: int,
                      temperature: float, guidance_scale: float) -> torch.Tensor:
        """Energy-guided actions for normalised states (``guidance_scale=0``: the behaviour model alone)."""
        guidance = None if guidance_scale == 0 else Guidance(classifier=EnergyGuide(self.energy, obs_n),
                                                             w_cg=float(guidance_scale))
        prior = torch.zeros(obs_n.shape[0], self.action_dim, device=obs_n.device)
        out = self.actor_ema.sample(prior, solver=solver, steps=int(steps), condition=obs_n, guidance=guidance,
                                    temperature=float(temperature), generator=generator)
        return out.x.clamp(-1.0, 1.0)

    def sample_actions(self, obs: torch.Tensor, generator: torch.Generator | None = None, *, solver: str,
                       steps: int, temperature: float, guidance_scale: float, candidates: int, selection: str,
                       alpha: float) -> torch.Tensor:
        if candidates < 1:
            raise ValueError(f"candidates must be >= 1, got {candidates}")
        b, n = obs.shape[0], int(candidates)
        rep = self.normalize_obs(obs).repeat_interleave(n, dim=0)
        acts = self.sample_guided(rep, generator, solver, steps, temperature, guidance_scale)
        if n == 1:
            return acts
        q = self.critic.target_min(rep, acts).reshape(b, n)
        return select_by_q(acts.reshape(b, n, self.action_dim), q, selection, alpha, generator)
