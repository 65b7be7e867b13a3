"""gymnasium-robotics tasks: PointMaze (D4RL maze2d), AntMaze and FrankaKitchen.

Observations are flattened to one array so every low-dim model sees one vector:

* PointMaze: ``[observation (x, y, vx, vy), desired_goal]`` (6);
* AntMaze: ``[achieved_goal (x, y), observation (27), desired_goal]`` (31): the first 29 entries are
  D4RL antmaze's observation (torso position then the rest of qpos and qvel; contact forces, which
  Ant-v5 adds by default, are left out as in D4RL), followed by the goal, which gymnasium-robotics
  draws per episode where D4RL kept it fixed;
* FrankaKitchen: its 59-d robot + object state.

* PointMaze keeps gymnasium-robotics' continuing task with a sparse reward (1 per step at the
  goal), which is D4RL maze2d's reward, so the D4RL maze2d references normalise the return.
  gymnasium-robotics draws the start and goal cells per episode where D4RL fixed the goal, so the
  normalised score compares with D4RL's tables only approximately; success is exact.
* AntMaze ends the episode at the goal (``continuing_task=False``), so the return is success (0/1)
  and D4RL's antmaze normalisation is 100 * success.
* FrankaKitchen is scored by sub-tasks completed out of four (D4RL's kitchen normalisation:
  100 * completed / 4); ``kitchen-complete``/``kitchen-partial`` share D4RL's microwave, kettle,
  light switch, slide cabinet tasks and ``kitchen-mixed`` has the bottom burner in place of the slider.
"""

from __future__ import annotations

import functools
from typing import Any

import gymnasium as gym
import numpy as np

from dmzoo.envs.registry import Task, register_task
from dmzoo.envs.scores import d4rl_metric_score, d4rl_return_score


class FlattenGoalObservation(gym.ObservationWrapper):
    """A goal-env dict observation -> the concatenation of ``keys`` in that order."""

    def __init__(self, env: gym.Env, keys: tuple[str, ...] = ("observation", "desired_goal")) -> None:
        super().__init__(env)
        self.keys = keys
        dim = sum(int(np.prod(env.observation_space[k].shape)) for k in keys)
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(dim,), dtype=np.float64)

    def observation(self, observation: dict[str, Any]) -> np.ndarray:
        return np.concatenate([np.asarray(observation[k], dtype=np.float64).reshape(-1) for k in self.keys])


def _success_metric(info: dict[str, Any]) -> dict[str, float]:
    return {"success": float(bool(info.get("success", False)))}


def _make_robotics(
    env_id: str, kwargs: dict[str, Any], keys: tuple[str, ...], render_mode: str | None, max_episode_steps: int
) -> gym.Env:
    import gymnasium_robotics

    gym.register_envs(gymnasium_robotics)
    env = gym.make(env_id, render_mode=render_mode, max_episode_steps=max_episode_steps, disable_env_checker=True, **kwargs)
    return FlattenGoalObservation(env, keys)


MAZES: dict[str, tuple[str, int, int]] = {  # name -> (map, point-maze steps, ant-maze steps), D4RL's lengths
    "umaze": ("UMaze", 300, 700),
    "medium": ("Medium", 600, 1000),
    "large": ("Large", 800, 1000),
}

for _size, (_map, _point_steps, _ant_steps) in MAZES.items():
    register_task(
        Task(
            name=f"pointmaze-{_size}",
            factory=functools.partial(_make_robotics, f"PointMaze_{_map}-v3", {}, ("observation", "desired_goal")),
            max_episode_steps=_point_steps,
            shape_meta={"obs": {"obs": {"shape": [6], "type": "low_dim"}}, "action": {"shape": [2]}},
            dataset=f"maze2d-{_size}",
            score=d4rl_return_score(f"maze2d-{_size}"),
            score_name=f"D4RL-normalised return (maze2d-{_size}); success = goal reached",
            step_metrics=_success_metric,
            requires=("gymnasium_robotics", "mujoco"),
            description=f"PointMaze_{_map}-v3, sparse reward (D4RL maze2d)",
            tags=("maze", "d4rl", "low_dim"),
        )
    )
    register_task(
        Task(
            name=f"antmaze-{_size}",
            factory=functools.partial(
                _make_robotics,
                f"AntMaze_{_map}-v5",
                {"continuing_task": False, "include_cfrc_ext_in_observation": False},
                ("achieved_goal", "observation", "desired_goal"),
            ),
            max_episode_steps=_ant_steps,
            shape_meta={"obs": {"obs": {"shape": [31], "type": "low_dim"}}, "action": {"shape": [8]}},
            dataset=f"antmaze-{_size}-play" if _size != "umaze" else "antmaze-umaze",
            score=d4rl_return_score(f"antmaze-{_size}"),
            score_name=f"D4RL-normalised return (antmaze-{_size}: 100 * success)",
            step_metrics=_success_metric,
            requires=("gymnasium_robotics", "mujoco"),
            description=f"AntMaze_{_map}-v5, ends at the goal",
            tags=("maze", "d4rl", "low_dim"),
        )
    )

KITCHEN_TASKS: dict[str, tuple[str, ...]] = {
    "kitchen-complete": ("microwave", "kettle", "light switch", "slide cabinet"),
    "kitchen-partial": ("microwave", "kettle", "light switch", "slide cabinet"),
    "kitchen-mixed": ("microwave", "kettle", "bottom burner", "light switch"),
}
KITCHEN_EPISODE_STEPS = 280  # D4RL's kitchen episode length


def _kitchen_metrics(info: dict[str, Any]) -> dict[str, float]:
    done = len(info.get("episode_task_completions", ()))
    return {"tasks_completed": float(done), "success": float(done >= 4)}


for _name, _subtasks in KITCHEN_TASKS.items():
    register_task(
        Task(
            name=_name,
            factory=functools.partial(
                _make_robotics, "FrankaKitchen-v1", {"tasks_to_complete": list(_subtasks)}, ("observation",)
            ),
            max_episode_steps=KITCHEN_EPISODE_STEPS,
            shape_meta={"obs": {"obs": {"shape": [59], "type": "low_dim"}}, "action": {"shape": [9]}},
            dataset=_name,
            score=d4rl_metric_score("kitchen", "tasks_completed"),
            score_name="D4RL-normalised sub-tasks completed (100 * completed / 4); success = all four",
            step_metrics=_kitchen_metrics,
            requires=("gymnasium_robotics", "mujoco"),
            description=f"FrankaKitchen-v1: {', '.join(_subtasks)}",
            tags=("kitchen", "d4rl", "low_dim"),
        )
    )

