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

from collections.abc import Mapping
from typing import Any

import torch

from .behaviour_candidates import BehaviourCandidatesPolicy
from .options import pick_rows, sample_index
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
class IDQL(BehaviourCandidatesPolicy):
    """IDQL; see the module docstring and :class:`~dmzoo.algos.behaviour_candidates.BehaviourCandidatesPolicy`
    for the constructor (``LNResnet`` behaviour policy, ``iql_tau`` 0.7 for locomotion).

    Sampling options: ``solver``, ``steps``, ``temperature``, ``candidates``, ``weight``, ``beta``
    (softmax inverse temperature), ``selection``.
    """

    default_network = "LNResnet"
    default_sampling: dict[str, Any] = {"solver": "ddpm", "steps": 5, "temperature": 0.5, "candidates": 256,
                                        "weight": "expectile", "beta": 10.0, "selection": "sample"}

    def check_sampling(self, sampling: Mapping[str, Any]) -> None:
        if sampling["weight"] not in WEIGHTS or sampling["selection"] not in SELECTIONS:
            raise ValueError(f"sampling.weight must be one of {WEIGHTS} and sampling.selection one of "
                             f"{SELECTIONS}, got {sampling['weight']!r} and {sampling['selection']!r}")

    def sample_actions(self, obs: torch.Tensor, generator: torch.Generator | None = None, *, solver: str,
                       steps: int, temperature: float, candidates: int, weight: str, beta: float,
                       selection: str) -> torch.Tensor:
        rep, acts = self.draw_candidates(obs, generator, solver, steps, temperature, candidates)
        adv = self.advantages(rep, acts).reshape(obs.shape[0], int(candidates))
        w = candidate_weights(adv, weight, self.iql_tau, float(beta))
        return select_candidates(acts.reshape(obs.shape[0], int(candidates), self.action_dim), w, adv, selection,
                                 generator)
