"""Gymnasium MuJoCo v5 locomotion tasks, scored as D4RL-normalised return.

The D4RL datasets were collected on the v2 environments; v5 keeps their dynamics and reward for
Hopper, HalfCheetah and Walker2d (v5 fixes bugs in observation bookkeeping), so the D4RL reference
returns still apply. Episodes are 1000 steps; Hopper and Walker2d terminate when they fall.
"""

from __future__ import annotations

import functools

import gymnasium as gym

from dmzoo.envs.registry import Task, register_task
from dmzoo.envs.scores import d4rl_return_score

LOCOMOTION_EPISODE_STEPS = 1000

# name -> (gymnasium id, D4RL env key, obs dim, action dim)
LOCOMOTION_ENVS: dict[str, tuple[str, str, int, int]] = {
    "hopper": ("Hopper-v5", "hopper", 11, 3),
    "halfcheetah": ("HalfCheetah-v5", "halfcheetah", 17, 6),
    "walker2d": ("Walker2d-v5", "walker2d", 17, 6),
}


def _make_locomotion(env_id: str, render_mode: str | None, max_episode_steps: int) -> gym.Env:
    return gym.make(env_id, render_mode=render_mode, max_episode_steps=max_episode_steps, disable_env_checker=True)


for _name, (_env_id, _d4rl, _obs_dim, _act_dim) in LOCOMOTION_ENVS.items():
    register_task(
        Task(
            name=_name,
            factory=functools.partial(_make_locomotion, _env_id),
            max_episode_steps=LOCOMOTION_EPISODE_STEPS,
            shape_meta={"obs": {"obs": {"shape": [_obs_dim], "type": "low_dim"}}, "action": {"shape": [_act_dim]}},
            dataset=f"{_name}-medium",
            score=d4rl_return_score(_d4rl),
            score_name=f"D4RL-normalised return ({_d4rl}: 0 random, 100 expert)",
            requires=("mujoco",),
            description=f"{_env_id} (gymnasium MuJoCo)",
            tags=("locomotion", "d4rl", "low_dim"),
        )
    )
