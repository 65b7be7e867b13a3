"""robosuite manipulation tasks (Lift, PickPlaceCan, NutAssemblySquare) as gymnasium envs.

robosuite is an optional extra (``pip install dmzoo[robomimic]`` plus robosuite itself with
``--no-deps``); the tasks are always registered and report themselves unavailable without it.

robosuite's own ``GymWrapper`` flattens every observation into one vector; the models here are
built from Robomimic's per-key low-dim layout (``object``, ``robot0_eef_pos``, ``robot0_eef_quat``,
``robot0_gripper_qpos``), so this adapter returns a dict with exactly those keys (plus camera
images for the image variants). An episode terminates on success, as Robomimic's rollouts stop.

Image variants render with off-screen multisampling, shadows and reflections turned off: with two
84 px cameras that took rendering from 7 to 26 steps per second on a 2-core machine.
"""

from __future__ import annotations

import functools
from typing import Any

import gymnasium as gym
import numpy as np

from dmzoo.envs.registry import Task, register_task
from dmzoo.envs.scores import success_score

LOW_DIM_KEYS = ("object", "robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos")
IMAGE_CAMERAS = ("agentview", "robot0_eye_in_hand")
ROBOSUITE_EPISODE_STEPS = 400  # Robomimic's / Diffusion Policy's rollout horizon for these tasks

# name -> (robosuite env name, object-state dim, default dataset). Lift's is the demos generated
# here with robosuite; can / square name Robomimic's proficient-human sets, imported from HDF5.
ROBOSUITE_ENVS: dict[str, tuple[str, int, str]] = {
    "lift": ("Lift", 10, "lift"),
    "can": ("PickPlaceCan", 14, "can-ph"),
    "square": ("NutAssemblySquare", 14, "square-ph"),
}
_LOW_DIM_SHAPES = {"robot0_eef_pos": 3, "robot0_eef_quat": 4, "robot0_gripper_qpos": 2}


def apply_fast_render_settings(sim: Any) -> None:
    """Turn off off-screen multisampling, shadows and reflections of a robosuite ``MjSim``.

    ``offsamples`` is read when the GL context is made, so the context is rebuilt after the change
    (the same path robosuite takes when the off-screen size changes).
    """
    import mujoco

    sim.model.vis.quality.offsamples = 0
    ctx = getattr(sim, "_render_context_offscreen", None)
    if ctx is None:
        return
    ctx.scn.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
    ctx.scn.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
    ctx.con.free()
    ctx._set_mujoco_context_and_buffers()


class RobosuiteEnv(gym.Env):
    """A robosuite manipulation env with Robomimic-style dict observations and gymnasium's API."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(
        self,
        env_name: str,
        robots: str = "Panda",
        cameras: tuple[str, ...] = (),
        image_size: int = 84,
        render_mode: str | None = None,
        control_freq: int = 20,
    ) -> None:
        import robosuite

        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.render_mode = render_mode
        self.cameras = tuple(cameras)
        self.image_size = int(image_size)
        offscreen = bool(self.cameras) or render_mode == "rgb_array"
        self._env = robosuite.make(
            env_name,
            robots=robots,
            has_renderer=False,
            has_offscreen_renderer=offscreen,
            use_camera_obs=bool(self.cameras),
            camera_names=list(self.cameras) or "agentview",
            camera_heights=self.image_size,
            camera_widths=self.image_size,
            use_object_obs=True,
            reward_shaping=False,
            control_freq=control_freq,
            ignore_done=True,  # gymnasium's TimeLimit cuts episodes, as a truncation
            hard_reset=False,  # keep one sim (and GL context) for the env's life
        )
        if offscreen:
            apply_fast_render_settings(self._env.sim)
        obs = self._env.reset()
        spaces: dict[str, gym.spaces.Space] = {
            k: gym.spaces.Box(-np.inf, np.inf, shape=self._low_dim(obs, k).shape, dtype=np.float64) for k in LOW_DIM_KEYS
        }
        for cam in self.cameras:
            spaces[f"{cam}_image"] = gym.spaces.Box(0, 255, shape=(3, self.image_size, self.image_size), dtype=np.uint8)
        self.observation_space = gym.spaces.Dict(spaces)
        low, high = self._env.action_spec
        self.action_space = gym.spaces.Box(low.astype(np.float32), high.astype(np.float32), dtype=np.float32)

    @staticmethod
    def _low_dim(obs: dict[str, np.ndarray], key: str) -> np.ndarray:
        return np.asarray(obs["object-state" if key == "object" else key], dtype=np.float64)

    def _convert(self, obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        out = {k: self._low_dim(obs, k) for k in LOW_DIM_KEYS}
        for cam in self.cameras:
            # robosuite's images are HWC in its OpenGL convention (as stored in Robomimic datasets).
            out[f"{cam}_image"] = np.ascontiguousarray(np.moveaxis(obs[f"{cam}_image"], -1, 0))
        return out

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        super().reset(seed=seed)
        if seed is not None:
            # robosuite's placement samplers hold a reference to env.rng: reseed it in place.
            self._env.rng.bit_generator.state = np.random.default_rng(seed).bit_generator.state
        obs = self._env.reset()
        return self._convert(obs), {"success": False}

    def step(self, action: np.ndarray) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        obs, reward, _, info = self._env.step(np.asarray(action, dtype=np.float64))
        success = bool(self._env._check_success())
        info = dict(info)
        info["success"] = success
        return self._convert(obs), float(reward), success, False, info

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array":
            return None
        frame = self._env.sim.render(camera_name="agentview", height=256, width=256)
        return np.ascontiguousarray(frame[::-1])  # OpenGL's origin is bottom-left

    def close(self) -> None:
        self._env.close()


def _make_robosuite(env_name: str, cameras: tuple[str, ...], render_mode: str | None, max_episode_steps: int) -> gym.Env:
    env = RobosuiteEnv(env_name, cameras=cameras, render_mode=render_mode)
    return gym.wrappers.TimeLimit(env, max_episode_steps=max_episode_steps)


def _success_metric(info: dict[str, Any]) -> dict[str, float]:
    return {"success": float(bool(info.get("success", False)))}


for _name, (_env_name, _obj_dim, _dataset) in ROBOSUITE_ENVS.items():
    _low = {"object": {"shape": [_obj_dim], "type": "low_dim"}}
    _low.update({k: {"shape": [d], "type": "low_dim"} for k, d in _LOW_DIM_SHAPES.items()})
    _images = {f"{c}_image": {"shape": [3, 84, 84], "type": "rgb"} for c in IMAGE_CAMERAS}
    for _suffix, _cams, _obs in (("", (), _low), ("-image", IMAGE_CAMERAS, {**_low, **_images})):
        register_task(
            Task(
                name=f"{_name}{_suffix}",
                factory=functools.partial(_make_robosuite, _env_name, _cams),
                max_episode_steps=ROBOSUITE_EPISODE_STEPS,
                shape_meta={"obs": _obs, "action": {"shape": [7]}},
                dataset=_dataset if not _suffix else f"{_dataset}-image",
                score=success_score,
                score_name="success (1 if the task is solved within the episode)",
                step_metrics=_success_metric,
                requires=("robosuite", "mujoco"),
                description=f"robosuite {_env_name} (Panda), {'84 px cameras + ' if _suffix else ''}low-dim",
                tags=("robosuite", "image" if _suffix else "low_dim"),
            )
        )
