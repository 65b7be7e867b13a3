"""Gymnasium wrappers for evaluating decision-making models.

Stacking order used by :func:`dmzoo.envs.evaluate.make_eval_env` (inner to outer)::

    task env (TimeLimit inside) -> EpisodeStatistics -> [EpisodeVideo] -> [action transform]
        -> ObservationHistory(To) -> ActionChunk(Ta)

so the history records every environment step, including those inside an open-loop chunk, and
the chunk stops at the step where the episode ends. Time limits come from gymnasium's
``TimeLimit`` and surface as ``truncated``; ``terminated`` is reserved for the task's own ends
(falling over, reaching the goal), which is what bootstrapping and success accounting need.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np

from dmzoo.envs.registry import StepMetrics


class EpisodeStatistics(gym.Wrapper):
    """Accumulates return, length and the per-step metric maxima of the current episode.

    When the episode ends, ``info["episode"]`` holds ``return``, ``length``, ``terminated``,
    ``truncated``, ``success`` and one entry per metric (its maximum over the episode), plus the
    ``seed`` the episode was reset with (-1 if none), so a vector env's caller can attribute it.
    """

    def __init__(self, env: gym.Env, step_metrics: StepMetrics | None = None) -> None:
        super().__init__(env)
        self.step_metrics = step_metrics
        self._return = 0.0
        self._length = 0
        self._metrics: dict[str, float] = {}
        self._seed = -1

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        obs, info = self.env.reset(seed=seed, options=options)
        self._return, self._length, self._metrics = 0.0, 0, {}
        self._seed = -1 if seed is None else int(seed)
        return obs, info

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._return += float(reward)
        self._length += 1
        if self.step_metrics is not None:
            for key, value in self.step_metrics(info).items():
                self._metrics[key] = max(float(value), self._metrics.get(key, -np.inf))
        if terminated or truncated:
            info = dict(info)
            info["episode"] = {
                "return": self._return,
                "length": self._length,
                "terminated": bool(terminated),
                "truncated": bool(truncated),
                "success": bool(self._metrics.get("success", 0.0) > 0.0),
                "seed": self._seed,
                "metrics": dict(self._metrics),
            }
        return obs, reward, terminated, truncated, info


class ObservationHistory(gym.wrappers.FrameStackObservation):
    """The last ``n_obs_steps`` observations stacked on a new leading axis.

    At the start of an episode the history is padded by repeating the reset observation (Diffusion
    Policy's convention), so the model always sees ``n_obs_steps`` real observations. Dict
    observations are stacked per key. A thin name over gymnasium's ``FrameStackObservation``.
    """

    def __init__(self, env: gym.Env, n_obs_steps: int) -> None:
        if int(n_obs_steps) < 1:
            raise ValueError(f"n_obs_steps must be >= 1, got {n_obs_steps}")
        super().__init__(env, stack_size=int(n_obs_steps), padding_type="reset")
        self.n_obs_steps = int(n_obs_steps)


class ActionChunk(gym.Wrapper):
    """Executes a chunk of ``n_action_steps`` actions open-loop, then returns for re-planning.

    The action is an array ``(n_action_steps, *action_shape)``; the actions are applied in order
    and the chunk stops early at the step where the episode terminates or is truncated. The
    reward is the chunk's sum; ``info`` is the last step's, with ``info["chunk_steps"]`` the number
    of steps actually executed. gymnasium has no such wrapper (Diffusion Policy's MultiStepWrapper
    is tied to the old gym API), hence this one.
    """

    def __init__(self, env: gym.Env, n_action_steps: int) -> None:
        super().__init__(env)
        if int(n_action_steps) < 1:
            raise ValueError(f"n_action_steps must be >= 1, got {n_action_steps}")
        self.n_action_steps = int(n_action_steps)
        space = env.action_space
        if not isinstance(space, gym.spaces.Box):
            raise ValueError(f"ActionChunk needs a Box action space, got {space}")
        reps = (self.n_action_steps,) + (1,) * len(space.shape)
        self.action_space = gym.spaces.Box(
            np.tile(space.low[None], reps), np.tile(space.high[None], reps), dtype=space.dtype
        )

    def step(self, action: np.ndarray) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        action = np.asarray(action)
        expected = self.action_space.shape
        if action.shape != expected:
            raise ValueError(f"ActionChunk expects an action chunk of shape {expected}, got {action.shape}")
        total = 0.0
        obs, terminated, truncated, info = None, False, False, {}
        for k in range(self.n_action_steps):
            obs, reward, terminated, truncated, info = self.env.step(action[k])
            total += float(reward)
            if terminated or truncated:
                break
        info = dict(info)
        info["chunk_steps"] = k + 1
        return obs, total, terminated, truncated, info


class UnnormalizeAction(gym.ActionWrapper):
    """Maps the model's normalised actions to the env's through the model's own normaliser.

    ``unnormalize`` is a numpy function (e.g. ``lambda a: normalizer.unnormalize(a)`` wrapped with
    :func:`numpy_fn`); the wrapper's action space is ``[low, high]`` in the model's units (default
    ``[-1, 1]``, what min-max normalisers produce).
    """

    def __init__(
        self, env: gym.Env, unnormalize: Callable[[np.ndarray], np.ndarray], low: float = -1.0, high: float = 1.0
    ) -> None:
        super().__init__(env)
        self.unnormalize = unnormalize
        space = env.action_space
        self.action_space = gym.spaces.Box(low, high, shape=space.shape, dtype=np.float32)

    def action(self, action: np.ndarray) -> np.ndarray:
        return np.asarray(self.unnormalize(np.asarray(action)), dtype=self.env.action_space.dtype)


def numpy_fn(fn: Callable[[Any], Any], device: Any = "cpu") -> Callable[[np.ndarray], np.ndarray]:
    """Wrap a torch function (a normaliser's method) so it takes and returns numpy arrays.

    ``device`` is where the function's tensors live (a model's normaliser on the GPU needs its
    inputs there too).
    """
    import torch

    def wrapped(x: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            out = fn(torch.as_tensor(np.asarray(x), dtype=torch.float32, device=device))
        return out.detach().cpu().numpy() if isinstance(out, torch.Tensor) else np.asarray(out)

    return wrapped
