"""The agent protocol the evaluation runs, and how a trained module provides an agent.

An agent acts on a *batch* of observations, one row per parallel environment:

* ``act(obs) -> action``: ``obs`` is an array ``(num_envs, *obs_shape)`` or a dict of such arrays
  (with observation history, ``(num_envs, To, *shape)``); the result is ``(num_envs, *action_shape)``
  or, with action chunking, ``(num_envs, Ta, *action_shape)`` (a longer chunk ``(num_envs, H, ...)``
  with ``H > Ta`` is cut to its first ``Ta`` steps). numpy arrays or torch tensors are accepted.
* ``reset(mask)`` (optional): ``mask`` is a ``(num_envs,)`` bool array of the environments that just
  started a new episode; the agent clears their per-env state (queued actions, warm-start plans).
* ``n_obs_steps`` / ``n_action_steps`` (optional attributes): the history length ``To`` and chunk
  length ``Ta`` the evaluation uses when the caller does not give them.

A training-time algorithm (a ``LightningModule``) provides its agent through
``make_agent(**sampling) -> Agent`` (``sampling`` holds ``solver``, ``steps`` and the other
sampling options), or is itself an agent when it has ``act``; :func:`resolve_agent` applies that rule.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import gymnasium as gym
import numpy as np


@runtime_checkable
class Agent(Protocol):
    """Anything with a batched ``act``; see the module docstring for the full protocol."""

    def act(self, obs: Any) -> Any:
        """Actions for a batch of observations (one row per environment)."""
        ...


def resolve_agent(source: Any, sampling: dict[str, Any] | None = None) -> Agent:
    """The agent of ``source``: ``source.make_agent(**sampling)`` if it has one, else ``source`` if it acts.

    ``sampling`` is only allowed with ``make_agent``: a module without it could not honour the
    requested solver / step count, and silently ignoring them would report the wrong configuration.
    """
    sampling = dict(sampling or {})
    make = getattr(source, "make_agent", None)
    if callable(make):
        agent = make(**sampling)
    elif callable(getattr(source, "act", None)):
        if sampling:
            raise ValueError(
                f"{type(source).__name__} has act() but no make_agent(); cannot apply sampling options {sorted(sampling)}"
            )
        agent = source
    else:
        raise ValueError(f"{type(source).__name__} is not an agent: it has neither make_agent(**sampling) nor act(obs)")
    if not callable(getattr(agent, "act", None)):
        raise ValueError(f"make_agent() of {type(source).__name__} returned {type(agent).__name__}, which has no act(obs)")
    return agent


class RandomAgent:
    """Uniform random actions from a Box action space, from its own seeded generator (a baseline)."""

    def __init__(self, action_space: gym.spaces.Box, seed: int = 0, n_action_steps: int | None = None) -> None:
        if not isinstance(action_space, gym.spaces.Box):
            raise ValueError(f"RandomAgent needs a Box action space, got {action_space}")
        self.action_space = action_space
        self.n_action_steps = n_action_steps
        self.rng = np.random.default_rng(seed)

    def act(self, obs: Any) -> np.ndarray:
        first = next(iter(obs.values())) if isinstance(obs, dict) else obs
        batch = int(np.asarray(first).shape[0])
        chunk = () if self.n_action_steps is None else (self.n_action_steps,)
        low, high = self.action_space.low, self.action_space.high
        return self.rng.uniform(low, high, size=(batch, *chunk, *self.action_space.shape)).astype(self.action_space.dtype)
