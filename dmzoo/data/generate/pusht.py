"""PushT demonstrations from the scripted expert in gym-pusht's real simulator.

Two observation variants (the ``obs`` key); both stores also hold every other view:

``state``      gym-pusht's own 5-dim state ``[agent_x, agent_y, block_x, block_y, block_angle]``
               (angle in [0, 2 pi)), as in diffusion_policy's ``state`` key;
``keypoints``  diffusion_policy's low-dim observation: 9 block keypoints then the agent position
               (20 dims). The keypoints are :func:`dmzoo.envs.pusht.pusht_local_keypoints` (the
               ones the ``pusht-keypoints`` evaluation task observes; recorded in the card) placed
               at the block pose.

Extra keys: ``state`` (5), ``keypoint`` (9, 2), optionally ``img`` (96x96x3 uint8), and
``info/coverage`` / ``info/success``. Actions are the agent target positions in pixels, as the
environment takes them. An episode ends when the block covers more than 95 % of the goal
(``terminal``) or after ``max_steps`` steps (``truncated``), like gym-pusht's own limit of 300.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Literal

import numpy as np

from dmzoo.data.generate.common import Episode, write_dataset
from dmzoo.data.generate.pusht_expert import PushTExpert, block_keypoints
from dmzoo.data.store import EpisodeStore

ENV_ID = "gym_pusht/PushT-v0"
ObsType = Literal["state", "keypoints"]


def local_keypoints() -> np.ndarray:
    """The block-frame keypoints of the ``pusht-keypoints`` task, so data and evaluation agree."""
    from dmzoo.envs.pusht import pusht_local_keypoints

    return np.asarray(pusht_local_keypoints(), dtype=np.float64)


def pusht_keypoint_obs(state: np.ndarray) -> np.ndarray:
    """The 20-dim keypoint observation (9 block keypoints, then agent x, y) from a 5-dim state."""
    state = np.asarray(state, dtype=np.float64)
    return np.concatenate([block_keypoints(state[2:5], local_keypoints()).reshape(-1), state[:2]])


def _make_env(image: bool) -> object:
    import gym_pusht  # noqa: F401  (registers the environment)
    import gymnasium as gym

    return gym.make(ENV_ID, obs_type="pixels_agent_pos" if image else "state",
                    max_episode_steps=10_000)  # our own limit applies (max_steps)


def rollout_expert_episode(env: object, expert: PushTExpert, seed: int, max_steps: int = 300,
                           obs_type: ObsType = "state", image: bool = False) -> Episode:
    """One expert episode on ``env`` reset with ``seed``; returns the episode's arrays."""
    if obs_type not in ("state", "keypoints"):
        raise ValueError(f"obs_type must be 'state' or 'keypoints', got {obs_type!r}")
    raw, _ = env.reset(seed=seed)  # type: ignore[attr-defined]
    unwrapped = env.unwrapped  # type: ignore[attr-defined]
    expert.reset(env)
    rows: dict[str, list[np.ndarray]] = {k: [] for k in ("state", "action", "reward", "terminal", "truncated",
                                                         "coverage", "success")}
    imgs: list[np.ndarray] = []
    for t in range(max_steps):
        pos, ang = unwrapped.block.position, unwrapped.block.angle
        rows["state"].append(np.array([*unwrapped.agent.position, *pos, ang % (2 * math.pi)]))
        if image:
            imgs.append(np.asarray(raw["pixels"], dtype=np.uint8))
        action = expert.act()
        raw, reward, terminated, _, info = env.step(action)  # type: ignore[attr-defined]
        rows["action"].append(action)
        rows["reward"].append(float(reward))
        rows["terminal"].append(bool(terminated))
        rows["truncated"].append(bool(not terminated and t == max_steps - 1))
        rows["coverage"].append(float(info["coverage"]))
        rows["success"].append(bool(info["is_success"]))
        if terminated:
            break
    state = np.asarray(rows["state"], dtype=np.float32)
    local = local_keypoints()
    keypoint = np.stack([block_keypoints(s[2:5], local) for s in state.astype(np.float64)]).astype(np.float32)
    obs = state if obs_type == "state" else np.concatenate(
        [keypoint.reshape(len(state), -1), state[:, :2]], axis=1)
    ep: Episode = {
        "obs": obs,
        "action": np.asarray(rows["action"], dtype=np.float32),
        "reward": np.asarray(rows["reward"], dtype=np.float32),
        "terminal": np.asarray(rows["terminal"], dtype=bool),
        "truncated": np.asarray(rows["truncated"], dtype=bool),
        "state": state,
        "keypoint": keypoint,
        "info/coverage": np.asarray(rows["coverage"], dtype=np.float32),
        "info/success": np.asarray(rows["success"], dtype=bool),
    }
    if image:
        ep["img"] = np.stack(imgs)
    return ep


def _coverage_card(store: EpisodeStore) -> dict[str, float]:
    ends = store.episode_ends
    starts = np.concatenate([[0], ends[:-1]])
    cov = np.asarray(store.array("info/coverage")[:], dtype=np.float64)
    max_cov = np.maximum.reduceat(cov, starts)
    final_cov = cov[ends - 1]
    return {"max_coverage_mean": float(max_cov.mean()), "final_coverage_mean": float(final_cov.mean())}


def generate_pusht(out: str | Path, episodes: int = 200, *, seed: int = 0, obs_type: ObsType = "state",
                   image: bool = False, max_steps: int = 300, resume: bool = True, overwrite: bool = False,
                   progress: bool = True) -> EpisodeStore:
    """Generate ``episodes`` PushT expert demonstrations into a store at ``out``.

    Episode ``i`` resets the environment with seed ``seed + i``. Returns the finished store.
    """
    if max_steps <= 0:
        raise ValueError(f"max_steps must be positive, got {max_steps}")
    env = _make_env(image)
    expert = PushTExpert(rng=np.random.default_rng(seed))

    def make(i: int) -> Episode:
        # Tie-breaking randomness is re-seeded per episode so resumed runs match fresh ones.
        expert.rng = np.random.default_rng([seed, i])
        return rollout_expert_episode(env, expert, seed + i, max_steps, obs_type, image)

    obs_desc = ("gym-pusht state [agent_x, agent_y, block_x, block_y, block_angle]" if obs_type == "state"
                else "9 block keypoints (x, y) then agent (x, y); 20 dims")
    card = {
        "dataset": f"pusht_{obs_type}" + ("_image" if image else ""),
        "env_id": ENV_ID,
        "policy": "scripted push-primitive planner (dmzoo.data.generate.pusht_expert.PushTExpert): candidate "
                  "pushes simulated in a copy of the pymunk space, best kept, re-planned after each push",
        "obs_type": obs_type,
        "obs_description": obs_desc,
        "action_description": "agent target position in pixels [x, y]",
        "keypoints_local": local_keypoints().tolist(),
        "success_definition": "coverage of the goal > 0.95 (gym-pusht)",
        "seed": seed,
        "max_steps": max_steps,
    }
    try:
        return write_dataset(out, make, episodes=episodes, card=card, card_extra=_coverage_card,
                             attrs={"source": "generated", "env_id": ENV_ID, "generator": "pusht"},
                             resume=resume, overwrite=overwrite, desc=f"pusht[{obs_type}]", progress=progress)
    finally:
        env.close()  # type: ignore[attr-defined]


def render_state_image(env: object, state: np.ndarray) -> np.ndarray:
    """gym-pusht's 96 px observation image of a 5-dim state (agent xy, block xy, block angle)."""
    u = env.unwrapped  # type: ignore[attr-defined]
    u.agent.position = (float(state[0]), float(state[1]))
    # Angle before position: pymunk rotates about the centre of gravity, not the body origin.
    u.block.angle = float(state[4])
    u.block.position = (float(state[2]), float(state[3]))
    # Drawing uses the shapes' cached world positions, refreshed by re-indexing (or a physics step).
    u.space.reindex_shapes_for_body(u.block)
    u.space.reindex_shapes_for_body(u.agent)
    return np.asarray(u._render(visualize=False), dtype=np.uint8)


def relabel_pusht(source: str | Path, out: str | Path, *, obs_type: ObsType, image: bool = False,
                  overwrite: bool = False, progress: bool = True) -> EpisodeStore:
    """Write the episodes of a generated PushT store again with another observation variant.

    The expert and simulator are deterministic, so this gives the store a fresh run with
    ``obs_type`` would give, in seconds instead of the planner's minutes: ``obs`` and ``keypoint``
    are recomputed from the stored ``state``, and with ``image=True`` the 96 px ``img`` is
    rendered from it; everything else is copied.
    """
    if obs_type not in ("state", "keypoints"):
        raise ValueError(f"obs_type must be 'state' or 'keypoints', got {obs_type!r}")
    src = EpisodeStore.open(source)
    missing = {"state", "action", "reward", "info/coverage"} - set(src.keys)
    if missing:
        raise ValueError(f"{source} is not a generated PushT store: it lacks keys {sorted(missing)}")
    local = local_keypoints()
    render_env = None
    if image:
        render_env = _make_env(False)
        render_env.reset(seed=0)  # type: ignore[attr-defined]

    def make(i: int) -> Episode:
        ep = src.episode(i)
        state = ep["state"].astype(np.float64)
        if render_env is not None:
            ep["img"] = np.stack([render_state_image(render_env, s) for s in state])
        keypoint = np.stack([block_keypoints(s[2:5], local) for s in state])
        ep["keypoint"] = keypoint.astype(np.float32)
        ep["obs"] = (state if obs_type == "state" else
                     np.concatenate([keypoint.reshape(len(state), -1), state[:, :2]], axis=1)).astype(np.float32)
        return ep

    keep = ("policy", "env_id", "action_description", "success_definition", "seed", "max_steps")
    card = {k: v for k, v in src.card.items() if k in keep}
    card.update({
        "dataset": f"pusht_{obs_type}" + ("_image" if image or "img" in src.keys else ""),
        "obs_type": obs_type,
        "obs_description": ("gym-pusht state [agent_x, agent_y, block_x, block_y, block_angle]" if obs_type == "state"
                            else "9 block keypoints (x, y) then agent (x, y); 20 dims"),
        "keypoints_local": local.tolist(),
        "relabelled_from": str(source),
        "source_generation_wall_time_s": src.card.get("wall_time_s"),
    })
    return write_dataset(out, make, episodes=src.num_episodes, card=card, card_extra=_coverage_card,
                         attrs={"source": "generated", "env_id": ENV_ID, "generator": "pusht",
                                "relabelled_from": str(source)},
                         resume=False, overwrite=overwrite, desc=f"relabel[{obs_type}]", progress=progress)
