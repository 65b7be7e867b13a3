"""Deterministic toy environments and agents for the evaluation tests (no simulator needed)."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from dmzoo.envs.registry import Task, register_task, unregister_task
from dmzoo.envs.scores import return_score

TOY_TASK = "toy-counting"


class CountingEnv(gym.Env):
    """obs = [steps taken, c] with c = (seed % 1000) / 1000; reward = action; ends after 2 + seed % 7 steps.

    ``applied`` lists the actions in the order they reached the env, for the chunking test.
    """

    metadata = {"render_modes": ["rgb_array"]}

    def __init__(self, render_mode: str | None = None) -> None:
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(2,), dtype=np.float64)
        self.action_space = gym.spaces.Box(-1e6, 1e6, shape=(1,), dtype=np.float64)
        self.render_mode = render_mode
        self.t, self.c, self.length = 0, 0.0, 1
        self.applied: list[float] = []

    def _obs(self) -> np.ndarray:
        return np.array([float(self.t), self.c])

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        s = 0 if seed is None else int(seed)
        self.t, self.c, self.length = 0, (s % 1000) / 1000.0, 2 + s % 7
        self.applied = []
        return self._obs(), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        a = float(np.asarray(action).reshape(-1)[0])
        self.applied.append(a)
        self.t += 1
        terminated = self.t >= self.length
        return self._obs(), a, terminated, False, {"success": terminated and self.c > 0.5, "c": self.c}

    def render(self) -> np.ndarray:
        return np.full((8, 8, 3), self.t * 20 % 255, dtype=np.uint8)


def _factory(render_mode: str | None, max_episode_steps: int) -> gym.Env:
    return gym.wrappers.TimeLimit(CountingEnv(render_mode), max_episode_steps=max_episode_steps)


def _metrics(info: dict) -> dict[str, float]:
    return {"success": float(bool(info.get("success", False))), "c": float(info.get("c", 0.0))}


def register_toy(max_episode_steps: int = 50) -> Task:
    """(Re-)register the toy task, so each test process and DDP worker has it."""
    unregister_task(TOY_TASK)
    return register_task(
        Task(
            name=TOY_TASK, factory=_factory, max_episode_steps=max_episode_steps,
            shape_meta={"obs": {"obs": {"shape": [2], "type": "low_dim"}}, "action": {"shape": [1]}},
            dataset="none", score=return_score, score_name="return", step_metrics=_metrics,
        )
    )


class ScriptedAgent:
    """Deterministic per row: action = 10 * c + t, so each env's actions depend on its own obs only."""

    def __init__(self) -> None:
        self.resets: list[np.ndarray] = []

    def act(self, obs: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs)
        return (10.0 * obs[:, 1:2] + obs[:, 0:1]).astype(np.float64)

    def reset(self, mask: np.ndarray) -> None:
        self.resets.append(np.asarray(mask).copy())


def expected_return(seed: int) -> float:
    """Closed form of the scripted agent's return on the toy env: sum_{t<L} (10c + t)."""
    c, length = (seed % 1000) / 1000.0, 2 + seed % 7
    return sum(10.0 * c + t for t in range(length))
