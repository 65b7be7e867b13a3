"""Every registered task resets, steps with random actions and scores a (truncated) episode."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dmzoo.envs.evaluate import make_eval_env
from dmzoo.envs.registry import get_task, list_tasks

BUILTIN = [t.name for t in list_tasks() if not t.name.startswith("toy-")]
STEPS = 3


def test_expected_tasks_are_registered():
    names = set(BUILTIN)
    for required in (
        "pusht", "pusht-keypoints", "pusht-corners", "pusht-image", "hopper", "halfcheetah", "walker2d",
        "pointmaze-umaze", "pointmaze-medium", "pointmaze-large", "antmaze-umaze", "kitchen-mixed",
        "lift", "can", "square",
    ):
        assert required in names


def _check_space(space, task):
    meta = task.shape_meta["obs"]
    if task.array_obs:
        assert list(space.shape) == meta["obs"]["shape"]
    else:
        assert sorted(space.spaces) == sorted(meta), "obs keys differ from shape_meta"
        for key, sub in meta.items():
            assert list(space[key].shape) == sub["shape"], key


@pytest.mark.parametrize("name", BUILTIN)
def test_task_resets_steps_and_scores(name):
    task = get_task(name)
    ok, why = task.available()
    if not ok:
        pytest.skip(why)
    env = make_eval_env(task, max_episode_steps=STEPS)
    try:
        obs, _ = env.reset(seed=0)
        first = obs
        _check_space(env.observation_space, task)
        assert env.observation_space.contains(obs) or isinstance(obs, dict)
        assert list(env.action_space.shape) == task.shape_meta["action"]["shape"]
        env.action_space.seed(0)
        for t in range(STEPS):
            obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
            assert np.isfinite(reward)
            if terminated or truncated:
                break
        assert "episode" in info, "episode must end (truncated) after max_episode_steps"
        ep = info["episode"]
        assert ep["length"] == t + 1
        assert ep["truncated"] or ep["terminated"]
        from dmzoo.envs.scores import EpisodeRecord

        rec = EpisodeRecord(0, 0, ep["return"], ep["length"], ep["terminated"], ep["truncated"], ep["success"], metrics=ep["metrics"])
        assert math.isfinite(task.score_episode(rec))
        again, _ = env.reset(seed=0)  # the same seed gives the same initial state
        if isinstance(first, dict):
            assert all(np.array_equal(first[k], again[k]) for k in first)
        else:
            np.testing.assert_array_equal(first, again)
    finally:
        env.close()


def test_image_task_with_history_and_chunks():
    """Dict observations are stacked per key and batched per env through the vector env."""
    from dmzoo.envs.evaluate import evaluate

    shapes = []

    class Recorder:
        n_obs_steps, n_action_steps = 2, 3

        def act(self, obs):
            shapes.append({k: v.shape for k, v in obs.items()})
            return np.full((obs["agent_pos"].shape[0], 3, 2), 256.0, dtype=np.float32)

    result = evaluate(Recorder(), "pusht-image", episodes=2, num_envs=2, seed=0, max_episode_steps=6)
    assert shapes[0] == {"image": (2, 2, 3, 96, 96), "agent_pos": (2, 2, 2)}
    assert [r.length for r in result.records] == [6, 6] and len(shapes) == 2  # two chunks of three steps


def test_spaces_match_shape_meta():
    task = get_task("hopper")
    obs_space, act_space = task.spaces()
    assert list(obs_space.shape) == task.shape_meta["obs"]["obs"]["shape"]
    assert act_space.shape == task.action_shape


def test_unknown_task_lists_the_registered_ones():
    with pytest.raises(ValueError, match="hopper"):
        get_task("hoppper")


def test_image_rendering_turns_off_msaa_shadows_and_reflections():
    task = get_task("lift-image")
    ok, why = task.available()
    if not ok:
        pytest.skip(why)
    import mujoco

    env = task.make_env(max_episode_steps=2)
    try:
        sim = env.unwrapped._env.sim
        ctx = sim._render_context_offscreen
        assert sim.model.vis.quality.offsamples == 0
        assert ctx.scn.flags[mujoco.mjtRndFlag.mjRND_SHADOW] == 0
        assert ctx.scn.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] == 0
        obs, _ = env.reset(seed=0)
        assert obs["agentview_image"].std() > 0  # it still renders a scene, not a blank frame
    finally:
        env.close()
