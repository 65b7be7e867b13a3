"""PushT tasks (gym-pusht): state, keypoints and image observations.

* ``pusht`` - gym-pusht's 5-d state ``[agent_x, agent_y, block_x, block_y, block_angle]``.
* ``pusht-keypoints`` - Diffusion Policy's low-dim observation: 9 block keypoints + agent position
  (20 dims). gym-pusht has no such observation type, so the keypoints are computed from the block
  pose: the local keypoints are chosen the way Diffusion Policy chose them (farthest-point sampling
  with seed 0 over the pixels of the block drawn at its reference pose, plus a small uniform shift),
  and moved to the world by the block's position and angle.
* ``pusht-corners`` - gym-pusht's own ``environment_state_agent_pos``: the 8 corners of the T's two
  rectangles + agent position (18 dims).
* ``pusht-image`` - 96x96 RGB (channel-first uint8) + agent position.

Score: the maximum over the episode of the env's reward ``clip(coverage / 0.95, 0, 1)`` (Diffusion
Policy's reported metric); success is the env's own ``coverage > 0.95``.
"""

from __future__ import annotations

import functools
from typing import Any

import gymnasium as gym
import numpy as np

from dmzoo.envs.registry import Task, register_task
from dmzoo.envs.scores import max_metric_score

PUSHT_EPISODE_STEPS = 300  # gym-pusht's registered limit; Diffusion Policy evaluated 300 steps too.


def _pusht_metrics(info: dict[str, Any]) -> dict[str, float]:
    coverage = float(info.get("coverage", 0.0))
    return {
        "coverage": coverage,
        "reward": float(np.clip(coverage / 0.95, 0.0, 1.0)),
        "success": float(bool(info.get("is_success", False))),
    }


@functools.lru_cache(maxsize=4)
def pusht_local_keypoints(n_keypoints: int = 9, seed: int = 0) -> np.ndarray:
    """Keypoints of the T block in its body frame, shape ``(n_keypoints, 2)``.

    The block is drawn at its reference pose (position (256, 300), angle 0) on a white 512x512
    canvas with the env's own drawing code; the pixels it covers are mapped back to the body frame
    and ``n_keypoints`` of them are picked by farthest-point sampling from a random start, then
    jittered by U(0, 1) - the procedure (and seed) behind Diffusion Policy's PushT keypoints.
    """
    import pygame
    import pymunk
    from gym_pusht.envs.pusht import PushTEnv
    from gym_pusht.envs.pymunk_override import DrawOptions

    if n_keypoints < 1:
        raise ValueError(f"n_keypoints must be >= 1, got {n_keypoints}")
    rng = np.random.default_rng(seed)
    space = pymunk.Space()
    body, _ = PushTEnv.add_tee(space, (256, 300), 0)
    screen = pygame.Surface((512, 512))
    screen.fill(pygame.Color("white"))
    space.debug_draw(DrawOptions(screen))
    img = np.asarray(pygame.surfarray.array3d(screen)).transpose(1, 0, 2)
    rows, cols = np.nonzero((img != 255).any(axis=-1))
    # pixel (row, col) is the world point (x=col, y=row); the reference pose has angle 0, so the
    # body frame is the world shifted by the body position.
    local = np.stack([cols, rows], axis=-1).astype(np.float64) - np.asarray(body.position, dtype=np.float64)
    chosen = [int(rng.choice(len(local)))]
    min_dist = np.linalg.norm(local - local[chosen[0]], axis=-1)
    for _ in range(n_keypoints - 1):
        nxt = int(np.argmax(min_dist))
        chosen.append(nxt)
        min_dist = np.minimum(min_dist, np.linalg.norm(local - local[nxt], axis=-1))
    keypoints = local[chosen] + rng.uniform(0.0, 1.0, size=(n_keypoints, 2))
    keypoints.setflags(write=False)
    return keypoints


def block_keypoints_world(block_pose: np.ndarray, local_keypoints: np.ndarray) -> np.ndarray:
    """World coordinates ``(n, 2)`` of body-frame keypoints for a block pose ``[x, y, angle]``."""
    x, y, angle = float(block_pose[0]), float(block_pose[1]), float(block_pose[2])
    c, s = np.cos(angle), np.sin(angle)
    rot = np.array([[c, -s], [s, c]])
    return local_keypoints @ rot.T + np.array([x, y])


class PushTKeypointObservation(gym.ObservationWrapper):
    """Replaces gym-pusht's state by 9 block keypoints + agent position (Diffusion Policy's 20-d obs)."""

    def __init__(self, env: gym.Env, local_keypoints: np.ndarray | None = None) -> None:
        super().__init__(env)
        self.local_keypoints = pusht_local_keypoints() if local_keypoints is None else np.asarray(local_keypoints)
        dim = self.local_keypoints.size + 2
        # keypoints of a block near a wall can leave [0, 512] a little; the bounds are generous.
        self.observation_space = gym.spaces.Box(-512.0, 1024.0, shape=(dim,), dtype=np.float64)

    def observation(self, observation: np.ndarray) -> np.ndarray:
        # gym-pusht's state is [agent_x, agent_y, block_x, block_y, block_angle].
        kps = block_keypoints_world(observation[2:5], self.local_keypoints)
        return np.concatenate([kps.reshape(-1), observation[:2]]).astype(np.float64)


class PushTCornerObservation(gym.ObservationWrapper):
    """Flattens gym-pusht's ``environment_state_agent_pos`` into ``[8 corners (16), agent_pos (2)]``."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.observation_space = gym.spaces.Box(0.0, 512.0, shape=(18,), dtype=np.float64)

    def observation(self, observation: dict[str, np.ndarray]) -> np.ndarray:
        return np.concatenate([observation["environment_state"], observation["agent_pos"]]).astype(np.float64)


class PushTImageObservation(gym.ObservationWrapper):
    """``{"image": (3, H, W) uint8, "agent_pos": (2,) float32}`` from gym-pusht's pixels_agent_pos."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        h, w, c = env.observation_space["pixels"].shape
        self.observation_space = gym.spaces.Dict(
            {
                "image": gym.spaces.Box(0, 255, shape=(c, h, w), dtype=np.uint8),
                "agent_pos": gym.spaces.Box(0.0, 512.0, shape=(2,), dtype=np.float32),
            }
        )

    def observation(self, observation: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        return {
            "image": np.ascontiguousarray(np.moveaxis(observation["pixels"], -1, 0)),
            "agent_pos": np.asarray(observation["agent_pos"], dtype=np.float32),
        }


def _make_pusht(obs_type: str, render_mode: str | None, max_episode_steps: int, image_size: int = 96) -> gym.Env:
    import gym_pusht  # noqa: F401  (registers gym_pusht/PushT-v0)

    base = {"keypoints": "state", "state": "state", "corners": "environment_state_agent_pos", "image": "pixels_agent_pos"}
    kwargs: dict[str, Any] = {"obs_type": base[obs_type], "max_episode_steps": max_episode_steps}
    # gym-pusht only supports rgb_array; the video recorder uses a smaller visualisation than the default 680 px.
    kwargs["render_mode"] = "rgb_array"
    kwargs["visualization_width"] = kwargs["visualization_height"] = 256
    if obs_type == "image":
        kwargs["observation_width"] = kwargs["observation_height"] = image_size
    env = gym.make("gym_pusht/PushT-v0", disable_env_checker=True, **kwargs)
    if obs_type == "keypoints":
        env = PushTKeypointObservation(env)
    elif obs_type == "corners":
        env = PushTCornerObservation(env)
    elif obs_type == "image":
        env = PushTImageObservation(env)
    return env


def _pusht_task(name: str, obs_type: str, obs_meta: dict[str, Any], dataset: str, description: str) -> Task:
    return Task(
        name=name,
        factory=functools.partial(_make_pusht, obs_type),
        max_episode_steps=PUSHT_EPISODE_STEPS,
        shape_meta={"obs": obs_meta, "action": {"shape": [2]}},
        dataset=dataset,
        score=max_metric_score("reward"),
        score_name="max reward clip(coverage/0.95, 0, 1) over the episode; success = coverage > 0.95",
        step_metrics=_pusht_metrics,
        requires=("gym_pusht",),
        description=description,
        tags=("pusht", "image" if obs_type == "image" else "low_dim"),
    )


for _task in (
    _pusht_task(
        "pusht", "state", {"obs": {"shape": [5], "type": "low_dim"}}, "pusht-state",
        "PushT, 5-d state (agent xy, block xy, angle)",
    ),
    _pusht_task(
        "pusht-keypoints", "keypoints", {"obs": {"shape": [20], "type": "low_dim"}}, "pusht-keypoints",
        "PushT, 9 block keypoints + agent xy (Diffusion Policy low-dim)",
    ),
    _pusht_task(
        "pusht-corners", "corners", {"obs": {"shape": [18], "type": "low_dim"}}, "pusht-state",
        "PushT, 8 block corners + agent xy (gym-pusht environment_state)",
    ),
    _pusht_task(
        "pusht-image", "image",
        {"image": {"shape": [3, 96, 96], "type": "rgb"}, "agent_pos": {"shape": [2], "type": "low_dim"}}, "pusht-image",
        "PushT, 96x96 RGB + agent xy",
    ),
):
    register_task(_task)
