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

from collections.abc import Mapping
from typing import Any

import torch

from .behaviour_candidates import BehaviourCandidatesPolicy
from .options import pick_rows, sample_index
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
class SfBC(BehaviourCandidatesPolicy):
    """SfBC; see the module docstring and :class:`~dmzoo.algos.behaviour_candidates.BehaviourCandidatesPolicy`
    for the constructor (``SfBC_UNet`` behaviour model).

    Sampling options: ``solver``, ``steps``, ``temperature``, ``candidates``, ``selection``, ``alpha``.
    """

    default_network = "SfBC_UNet"
    default_sampling: dict[str, Any] = {"solver": "ddpm", "steps": 5, "temperature": 0.5, "candidates": 50,
                                        "selection": "softmax", "alpha": 20.0}

    def check_sampling(self, sampling: Mapping[str, Any]) -> None:
        if sampling["selection"] not in SELECTIONS:
            raise ValueError(f"sampling.selection must be one of {SELECTIONS}, got {sampling['selection']!r}")

    def sample_actions(self, obs: torch.Tensor, generator: torch.Generator | None = None, *, solver: str,
                       steps: int, temperature: float, candidates: int, selection: str,
                       alpha: float) -> torch.Tensor:
        rep, acts = self.draw_candidates(obs, generator, solver, steps, temperature, candidates)
        q = self.critic.target_min(rep, acts).reshape(obs.shape[0], int(candidates))
        return select_by_q(acts.reshape(obs.shape[0], int(candidates), self.action_dim), q, selection, alpha,
                           generator)
