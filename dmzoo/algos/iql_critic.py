"""IQL's in-sample critic (Kostrikov et al. 2022), the block IDQL, SfBC and the pretrained critic share.

The critic never queries an action outside the dataset:

* ``V`` fits an upper expectile (``iql_tau``) of the target twin's ``min(Q1', Q2')(s, a)`` over
  dataset actions: ``L_V = |tau - 1(u < 0)| u^2`` with ``u = Q'(s, a) - V(s)``;
* both online Qs regress ``r + gamma (1 - d) V(s')``;
* the target twin follows by Polyak averaging (``tau``).

:class:`IQLCriticMixin` adds this critic to an :class:`~dmzoo.algos.offline_rl.OfflineRLPolicy`
subclass as two submodules, ``critic`` (:class:`~dmzoo.nn.TwinQ`) and ``value``
(:class:`~dmzoo.nn.VNetwork`); the state-dict keys are those IDQL always had. The critic can start
from a pretrained one (``pretrained_critic``: an export folder or a zoo name written by
``python -m dmzoo.algos.pretrained iql_critic ...``) and then stays **frozen** by default
(``freeze_critic=None`` means "frozen iff pretrained"), or is fine-tuned with ``freeze_critic=False``.
A frozen critic is not optimised and its targets do not move.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from dmzoo.nn import TwinQ, VNetwork

from .offline_rl import CRITIC_DEFAULTS, expectile_loss, polyak_update
from .options import merged_options


def iql_value_loss(critic: TwinQ, value: VNetwork, obs_n: torch.Tensor, action: torch.Tensor,
                   iql_tau: float) -> torch.Tensor:
    """``L_V``: the expectile regression of ``V(s)`` onto the target twin's ``min Q'(s, a)``."""
    return expectile_loss(critic.target_min(obs_n, action) - value(obs_n), iql_tau)


def iql_q_loss(critic: TwinQ, value: VNetwork, obs_n: torch.Tensor, action: torch.Tensor, reward: torch.Tensor,
               done: torch.Tensor, next_obs_n: torch.Tensor, discount: float) -> torch.Tensor:
    """Both online Qs regress ``r + gamma (1 - d) V(s')`` (``V`` not differentiated)."""
    with torch.no_grad():
        td = reward + discount * (1.0 - done) * value(next_obs_n)
    q1, q2 = critic(obs_n, action)
    return F.mse_loss(q1, td) + F.mse_loss(q2, td)


def update_twin_targets(critic: TwinQ, tau: float) -> None:
    """TwinQ.update_target's per-tensor loop, fused (same arithmetic)."""
    polyak_update(critic.q1_target, critic.q1, tau)
    polyak_update(critic.q2_target, critic.q2, tau)


def load_pretrained_iql(source: str, obs_dim: int, action_dim: int, critic_params: Mapping[str, Any]) -> Any:
    """The pretrained IQL critic at ``source`` (export folder or zoo name), checked against the sizes needed."""
    from .pretrained import load_pretrained  # the pretrained module builds on this one

    pre = load_pretrained(source, kind="iql_critic")
    mine = (obs_dim, action_dim, dict(critic_params))
    theirs = (pre.obs_dim, pre.action_dim, dict(pre.critic_params))
    if mine != theirs:
        raise ValueError(f"pretrained critic {source} has (obs_dim, action_dim, critic) = {theirs}, this model "
                         f"needs {mine}")
    return pre


class IQLCriticMixin:
    """The IQL critic as part of an offline-RL policy (see the module docstring).

    The host class calls :meth:`init_iql_critic` in its constructor (after
    ``OfflineRLPolicy.__init__``), adds :meth:`iql_config` to its ``config_params`` and
    :meth:`iql_optimizer_groups` to its ``optimizer_groups``, calls :meth:`iql_update` in ``update``
    and :meth:`update_critic_targets` in ``update_slow_copies``.
    """

    critic: TwinQ
    value: VNetwork

    def init_iql_critic(self, critic: Mapping[str, Any] | None, iql_tau: float, tau: float,
                        pretrained_critic: str | None = None, freeze_critic: bool | None = None) -> None:
        if not 0.0 < iql_tau < 1.0:
            raise ValueError(f"iql_tau must be in (0, 1), got {iql_tau}")
        if not 0.0 <= tau <= 1.0:
            raise ValueError(f"tau must be in [0, 1], got {tau}")
        if freeze_critic is not None and not isinstance(freeze_critic, bool):
            raise ValueError(f"freeze_critic must be true, false or null, got {freeze_critic!r}")
        self.critic_params = merged_options(CRITIC_DEFAULTS, critic, "critic")
        self.iql_tau, self.tau = float(iql_tau), float(tau)
        self.freeze_critic = bool(pretrained_critic) if freeze_critic is None else freeze_critic
        self.pretrained_critic_source = None if pretrained_critic is None else str(pretrained_critic)
        self.critic = TwinQ(self.obs_dim, self.action_dim, **self.critic_params)
        self.value = VNetwork(self.obs_dim, **self.critic_params)
        self.critic_normalizer_fixed = False
        if pretrained_critic is not None:
            self.load_pretrained_critic(pretrained_critic)
        if self.freeze_critic:
            self.critic.requires_grad_(False)
            self.value.requires_grad_(False)

    def load_pretrained_critic(self, source: str) -> None:
        """Copy a pretrained IQL critic (twin Q with targets, V) and its observation normaliser in.

        The normaliser comes along because the critic's inputs are observations normalised by it;
        :meth:`fit_normalizers` then keeps it (the actor trains in the same input space).
        """
        pre = load_pretrained_iql(source, self.obs_dim, self.action_dim, self.critic_params)
        self.critic.load_state_dict(pre.critic.state_dict())
        self.value.load_state_dict(pre.value.state_dict())
        self.obs_normalizer.load_state_dict(pre.obs_normalizer.state_dict())
        self.critic_normalizer_fixed = True

    def fit_normalizers(self, datamodule: Any) -> None:
        if self.critic_normalizer_fixed:
            return  # the pretrained critic's normaliser defines the input space (see load_pretrained_critic)
        super().fit_normalizers(datamodule)  # type: ignore[misc]

    def iql_config(self) -> dict[str, Any]:
        # An export must load without the pretrained folder: its weights already hold the critic.
        return {"critic": dict(self.critic_params), "iql_tau": self.iql_tau, "tau": self.tau,
                "pretrained_critic": None, "freeze_critic": self.freeze_critic}

    def iql_optimizer_groups(self) -> dict[str, Iterable[nn.Parameter]]:
        if self.freeze_critic:
            return {}
        return {"value": list(self.value.parameters()),
                "critic": [p for p in self.critic.parameters() if p.requires_grad]}

    def iql_update(self, opt: Mapping[str, Any], groups: Mapping[str, Iterable[nn.Parameter]],
                   obs_n: torch.Tensor, action: torch.Tensor, reward: torch.Tensor, done: torch.Tensor,
                   next_obs_n: torch.Tensor) -> dict[str, torch.Tensor]:
        """The value step, then the Q step; nothing when the critic is frozen. Returns the losses."""
        if self.freeze_critic:
            return {}
        value_loss = iql_value_loss(self.critic, self.value, obs_n, action, self.iql_tau)
        self.step_optimizer(opt["value"], value_loss, groups["value"])  # type: ignore[attr-defined]
        critic_loss = iql_q_loss(self.critic, self.value, obs_n, action, reward, done, next_obs_n, self.discount)
        self.step_optimizer(opt["critic"], critic_loss, groups["critic"])  # type: ignore[attr-defined]
        return {"value_loss": value_loss.detach(), "critic_loss": critic_loss.detach()}

    def update_critic_targets(self) -> None:
        if not self.freeze_critic:
            update_twin_targets(self.critic, self.tau)

    @torch.no_grad()
    def advantages(self, obs_n: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """``min(Q1', Q2')(s, a) - V(s)`` for matching rows."""
        return self.critic.target_min(obs_n, actions) - self.value(obs_n)
