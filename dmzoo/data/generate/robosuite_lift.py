"""robosuite Lift demonstrations from a scripted controller, written as a Robomimic HDF5 file.

The controller drives the Panda's default operational-space controller (position deltas, no
rotation) through four phases: hover 8 cm above the cube with the gripper open, descend until the
grasp site reaches the cube's centre, close the gripper for a fixed number of steps, lift. A demo
ends at robosuite's own success check (cube 4 cm above the table), as Robomimic's demos do.

The HDF5 file has Robomimic's layout (``data/demo_N/{obs,next_obs,actions,rewards,dones,states}``,
``model_file`` per demo so states replay, ``env_args`` and ``mask/train|valid``), so it is
importable by any Robomimic tool as well as by :func:`dmzoo.data.robomimic.import_robomimic`,
which turns it into the store.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import Any

import numpy as np

from dmzoo.data.generate.common import write_dataset
from dmzoo.data.store import EpisodeStore

ENV_NAME = "Lift"
# robosuite.make arguments; the same as the ``lift`` evaluation task builds.
ENV_KWARGS: dict[str, Any] = {
    "robots": "Panda", "has_renderer": False, "has_offscreen_renderer": False, "use_camera_obs": False,
    "use_object_obs": True, "reward_shaping": False, "control_freq": 20, "ignore_done": True, "hard_reset": False,
}
# Concatenations robosuite adds on top of the per-key observations; Robomimic files omit them.
_SKIP_OBS = ("robot0_proprio-state", "object-state")


class LiftScriptedPolicy:
    """Align, hover, descend, grasp and lift; ``act(obs)`` returns robosuite's 7-dim OSC action.

    Args:
        gain: proportional gain from position error (m) to the controller's [-1, 1] input.
        hover: height above the cube of the hover point (m).
        grasp_steps: steps the gripper is closed before lifting.
    """

    def __init__(self, gain: float = 10.0, hover: float = 0.08, grasp_steps: int = 10, lift: float = 0.2) -> None:
        self.gain, self.hover, self.grasp_steps, self.lift = gain, hover, grasp_steps, lift
        self.reset()

    def reset(self) -> None:
        self.phase, self._count = "hover", 0

    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        eef, cube = np.asarray(obs["robot0_eef_pos"]), np.asarray(obs["cube_pos"])
        gripper = -1.0  # open
        if self.phase == "hover":
            target = cube + [0.0, 0.0, self.hover]
            if np.linalg.norm(target - eef) < 0.01:
                self.phase = "descend"
        if self.phase == "descend":
            target = cube.copy()
            if np.linalg.norm(target - eef) < 0.008:
                self.phase = "grasp"
        if self.phase == "grasp":
            target, gripper = cube.copy(), 1.0
            self._count += 1
            if self._count > self.grasp_steps:
                self.phase = "lift"
        if self.phase == "lift":
            target, gripper = cube + [0.0, 0.0, self.lift], 1.0
        action = np.zeros(7)
        action[:3] = np.clip(self.gain * (target - eef), -1.0, 1.0)
        action[6] = gripper
        return action


def _low_dim(obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    out = {k: np.asarray(v, dtype=np.float64) for k, v in obs.items() if k not in _SKIP_OBS and not k.endswith("_image")}
    out["object"] = np.asarray(obs["object-state"], dtype=np.float64)  # Robomimic's name for object-state
    return out


def collect_lift_demos(path: str | Path, episodes: int, *, seed: int = 0, max_steps: int = 200,
                       progress: bool = True) -> dict[str, Any]:
    """Write ``episodes`` successful-or-timed-out scripted demos to a Robomimic HDF5 at ``path``.

    Resumable: demos are appended to ``<path>.partial`` and the file is renamed when complete.
    Demo ``i`` resets robosuite's placement RNG with seed ``seed + i``. Returns a summary.
    """
    import h5py
    import robosuite
    from tqdm import tqdm

    path = Path(path)
    tmp = path.with_name(path.name + ".partial")
    env = robosuite.make(ENV_NAME, **ENV_KWARGS)
    policy = LiftScriptedPolicy()
    t0 = time.perf_counter()
    with h5py.File(tmp, "a") as f:
        data = f.require_group("data")
        data.attrs["env_args"] = json.dumps({"env_name": ENV_NAME, "type": 1, "env_kwargs": ENV_KWARGS})
        done = sorted(int(k.split("_")[1]) for k in data if k.startswith("demo_"))
        first = len(done)
        if done != list(range(first)):
            raise ValueError(f"{tmp} holds demos {done[:5]}...; expected demo_0..demo_{first - 1}: remove it")
        for i in tqdm(range(first, episodes), initial=first, total=episodes, desc="lift", disable=not progress):
            env.rng.bit_generator.state = np.random.default_rng(seed + i).bit_generator.state
            obs = env.reset()
            policy.reset()
            rows: dict[str, list] = {"obs": [], "next_obs": [], "actions": [], "rewards": [], "dones": [], "states": []}
            for _ in range(max_steps):
                rows["states"].append(np.asarray(env.sim.get_state().flatten()))
                rows["obs"].append(_low_dim(obs))
                action = policy.act(obs)
                obs, reward, _, _ = env.step(action)
                success = bool(env._check_success())
                rows["actions"].append(action)
                rows["rewards"].append(float(reward))
                rows["dones"].append(int(success))
                rows["next_obs"].append(_low_dim(obs))
                if success:
                    break
            grp = data.create_group(f"demo_{i}.tmp")
            for name in ("actions", "rewards", "dones", "states"):
                grp.create_dataset(name, data=np.asarray(rows[name]))
            for name in ("obs", "next_obs"):
                sub = grp.create_group(name)
                for key in rows[name][0]:
                    sub.create_dataset(key, data=np.stack([r[key] for r in rows[name]]))
            grp.attrs["num_samples"] = len(rows["actions"])
            grp.attrs["model_file"] = env.sim.model.get_xml()
            data.move(f"demo_{i}.tmp", f"demo_{i}")  # a demo appears only once complete
            f.flush()
        names = [f"demo_{i}" for i in range(episodes)]
        n_valid = max(1, episodes // 10)
        for split, members in (("train", names[:-n_valid]), ("valid", names[-n_valid:])):
            key = f"mask/{split}"
            if key in f:
                del f[key]
            f.create_dataset(key, data=np.array(members, dtype="S"))
        data.attrs["total"] = int(sum(data[n].attrs["num_samples"] for n in names))
        successes = [bool(data[n]["dones"][-1]) for n in names]
    env.close()
    os.replace(tmp, path)
    return {"episodes": episodes, "success_rate": float(np.mean(successes)), "wall_time_s": time.perf_counter() - t0}


def generate_lift(out: str | Path, episodes: int = 20, *, seed: int = 0, max_steps: int = 200, resume: bool = True,
                  overwrite: bool = False, progress: bool = True) -> EpisodeStore:
    """Scripted Lift demos: a Robomimic HDF5 next to ``out`` (``<out>.hdf5``) and the store at ``out``."""
    from dmzoo.data.robomimic import import_robomimic

    out = Path(out)
    if out.exists() and not overwrite:
        raise FileExistsError(f"{out} already exists (pass overwrite=True / --overwrite to replace it)")
    hdf5 = out.with_suffix(".hdf5")
    if not resume:
        hdf5.with_name(hdf5.name + ".partial").unlink(missing_ok=True)
    summary = (collect_lift_demos(hdf5, episodes, seed=seed, max_steps=max_steps, progress=progress)
               if overwrite or not hdf5.exists() else {"wall_time_s": None})
    converted_path = out.with_name(f".{out.name}.robomimic")
    converted = import_robomimic(hdf5, converted_path, overwrite=True, env_id=f"robosuite/{ENV_NAME}",
                                 low_dim_keys=["object", "robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos"])
    try:
        keep = ("source_format", "env_args", "demos", "obs_keys", "low_dim_keys", "image_keys")
        attrs = {k: v for k, v in converted.attrs.items() if k in keep}
        attrs.update({"source": "generated", "env_id": f"robosuite/{ENV_NAME}", "generator": "robosuite_lift",
                      "robomimic_hdf5": str(hdf5)})
        card = {"dataset": "lift_scripted", "env_id": f"robosuite/{ENV_NAME}",
                "policy": "scripted hover-descend-grasp-lift controller on the Panda OSC_POSE controller "
                          "(dmzoo.data.generate.robosuite_lift.LiftScriptedPolicy)",
                "obs_description": "object (10), robot0_eef_pos (3), robot0_eef_quat (4), robot0_gripper_qpos (2)",
                "seed": seed, "max_steps": max_steps, "demo_collection_wall_time_s": summary["wall_time_s"]}
        return write_dataset(out, converted.episode, episodes=converted.num_episodes, card=card, attrs=attrs,
                             resume=False, overwrite=overwrite, success_key="terminal", desc="lift->store",
                             progress=progress)
    finally:
        import shutil

        shutil.rmtree(converted_path, ignore_errors=True)
