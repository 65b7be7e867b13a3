"""PushT expert and generator on gym-pusht's real simulator."""

import math

import numpy as np
import pytest

pytest.importorskip("gym_pusht")

import gym_pusht  # noqa: E402,F401
import gymnasium as gym  # noqa: E402

from dmzoo.data.generate.pusht import generate_pusht, local_keypoints, pusht_keypoint_obs  # noqa: E402
from dmzoo.data.generate.pusht_expert import (GOAL_POSE, KEYPOINTS_LOCAL, PushTExpert, PushTSim,  # noqa: E402
                                              T_RECTS, block_keypoints, block_polygon, pose_error, read_state)


def _env():
    return gym.make("gym_pusht/PushT-v0", obs_type="state")


def test_keypoints_match_gym_pusht_corners():
    env = _env()
    env.reset(seed=4)
    u = env.unwrapped
    corners = np.array([v for s in u._block_shapes for v in s.get_vertices()], dtype=np.float64)
    pose = np.array([*u.block.position, u.block.angle])
    np.testing.assert_allclose(block_keypoints(pose, corners), u.get_keypoints(u._block_shapes), atol=1e-9)
    # The outline has the T's area: 120 x 30 crossbar plus 30 x 90 stem.
    assert block_polygon(pose).area == pytest.approx(120 * 30 + 30 * 90)
    assert pose_error(GOAL_POSE) == 0.0


def test_keypoints_lie_inside_the_t_and_are_spread():
    assert KEYPOINTS_LOCAL.shape == (9, 2)
    for x, y in KEYPOINTS_LOCAL:
        assert any(x0 <= x <= x1 and y0 <= y <= y1 for x0, y0, x1, y1 in T_RECTS)
    d = np.linalg.norm(KEYPOINTS_LOCAL[:, None] - KEYPOINTS_LOCAL[None], axis=-1) + np.eye(9) * 1e9
    assert d.min() > 15.0  # farthest-point sampling keeps the points well apart


def test_keypoint_observation_layout():
    state = np.array([10.0, 20.0, 256.0, 256.0, math.pi / 2])
    obs = pusht_keypoint_obs(state)
    assert obs.shape == (20,)
    np.testing.assert_allclose(obs[-2:], [10.0, 20.0])
    # A quarter turn maps local (x, y) to (-y, x) about the block origin.
    kp = local_keypoints()
    np.testing.assert_allclose(obs[:2], [256.0 - kp[0, 1], 256.0 + kp[0, 0]], atol=1e-9)


def test_keypoint_observation_matches_the_evaluation_wrapper():
    from dmzoo.envs.pusht import PushTKeypointObservation

    env = PushTKeypointObservation(_env())
    obs, _ = env.reset(seed=2)
    state = env.unwrapped.get_obs()
    np.testing.assert_allclose(pusht_keypoint_obs(state), obs, atol=1e-9)


def test_private_simulation_tracks_the_environment():
    env = _env()
    env.reset(seed=1)
    u = env.unwrapped
    sim = PushTSim()
    sim.set_state(read_state(u))
    block = np.array(u.block.position)
    # Walk the agent through the block's centre so the push really moves the block.
    targets = np.linspace(np.array(u.agent.position), block + (block - np.array(u.agent.position)) * 0.5, 25)
    for t in targets:
        env.step(t.astype(np.float32))
        sim.step(t)
    real, simulated = read_state(u).block_pose, sim.get_state().block_pose
    assert np.linalg.norm(np.array(u.block.position) - block) > 1.0  # the block did move
    np.testing.assert_allclose(simulated[:2], real[:2], atol=1.0)
    assert abs(simulated[2] - real[2]) < 0.02


def test_expert_improves_coverage_on_a_fixed_seed():
    env = _env()
    env.reset(seed=5)
    expert = PushTExpert()
    expert.reset(env)
    start = env.unwrapped._get_coverage()
    best = start
    for _ in range(150):
        _, _, terminated, _, info = env.step(expert.act())
        best = max(best, info["coverage"])
        if terminated:
            break
    # Measured: seed 5 starts at coverage 0.0 and the expert reaches 0.975 after 96 steps.
    assert best > start + 0.5
    assert best > 0.9


@pytest.mark.parametrize("obs_type, obs_dim", [("state", 5), ("keypoints", 20)])
def test_short_generation_gives_valid_store_with_matching_card(tmp_path, obs_type, obs_dim):
    store = generate_pusht(tmp_path / "p.zarr", episodes=2, seed=3, obs_type=obs_type, max_steps=40,
                           progress=False)
    assert store.num_episodes == 2 and store.shapes()["obs"] == ((obs_dim,), "float32")
    card = store.card
    data = store.load_memory()
    ends = store.episode_ends
    returns = [data["reward"][s:e].sum() for s, e in zip([0, ends[0]], ends)]
    assert card["episodes"] == 2 and card["steps"] == len(data["reward"]) == ends[-1]
    assert card["return_mean"] == pytest.approx(np.mean(returns), rel=1e-5)
    assert card["max_coverage_mean"] == pytest.approx(
        np.mean([data["info/coverage"][s:e].max() for s, e in zip([0, ends[0]], ends)]), rel=1e-5)
    # Reward is gym-pusht's: coverage / 0.95 clipped to 1.
    np.testing.assert_allclose(data["reward"], np.clip(data["info/coverage"] / 0.95, 0, 1), atol=1e-6)
    # Each episode ends either by success (terminal) or by the 40-step limit (truncated).
    last = ends - 1
    assert np.all(data["terminal"][last] | data["truncated"][last])
    assert data["terminal"].sum() + data["truncated"].sum() == 2
    if obs_type == "keypoints":
        np.testing.assert_allclose(data["obs"][7], pusht_keypoint_obs(data["state"][7].astype(np.float64)),
                                   atol=1e-3)
    assert card["keypoints_local"] == local_keypoints().tolist()


def test_relabelled_store_equals_a_fresh_run(tmp_path):
    from dmzoo.data.generate.pusht import relabel_pusht

    state = generate_pusht(tmp_path / "s.zarr", episodes=1, seed=8, obs_type="state", max_steps=30, progress=False)
    fresh = generate_pusht(tmp_path / "k.zarr", episodes=1, seed=8, obs_type="keypoints", max_steps=30,
                           progress=False)
    relabelled = relabel_pusht(tmp_path / "s.zarr", tmp_path / "r.zarr", obs_type="keypoints", progress=False)
    a, b = fresh.load_memory(), relabelled.load_memory()
    assert sorted(a) == sorted(b)
    for key in a:
        np.testing.assert_allclose(a[key], b[key], atol=1e-4, err_msg=key)
    assert relabelled.card["return_mean"] == pytest.approx(state.card["return_mean"])
    with pytest.raises(ValueError, match="obs_type"):
        relabel_pusht(tmp_path / "s.zarr", tmp_path / "x.zarr", obs_type="pixels")


def test_images_rendered_from_stored_states_match_the_simulator(tmp_path):
    from dmzoo.data.generate.pusht import relabel_pusht

    fresh = generate_pusht(tmp_path / "i.zarr", episodes=1, seed=9, obs_type="keypoints", image=True, max_steps=12,
                           progress=False)
    generate_pusht(tmp_path / "s.zarr", episodes=1, seed=9, obs_type="state", max_steps=12, progress=False)
    rendered = relabel_pusht(tmp_path / "s.zarr", tmp_path / "r.zarr", obs_type="keypoints", image=True,
                             progress=False)
    a, b = fresh.episode(0)["img"].astype(np.int16), rendered.episode(0)["img"].astype(np.int16)
    assert a.shape == b.shape == (12, 96, 96, 3)
    # Measured: identical; a sub-pixel shift from the float32-rounded stored state would be tolerated.
    assert np.abs(a - b).mean() < 0.05
    assert rendered.card["dataset"] == "pusht_keypoints_image"


def test_goal_coverage_matches_gym_pusht():
    from dmzoo.data.generate.pusht_expert import goal_coverage

    env = _env()
    env.reset(options={"reset_to_state": [100.0, 100.0, 266.0, 251.0, math.pi / 4 + 0.1]})  # near the goal
    u = env.unwrapped
    pose = np.array([*u.block.position, u.block.angle])
    assert 0.1 < u._get_coverage() < 0.95  # measured 0.175 (gym-pusht sets the angle after the position)
    assert goal_coverage(pose) == pytest.approx(u._get_coverage(), abs=1e-9)
    assert goal_coverage(GOAL_POSE) == pytest.approx(1.0)
