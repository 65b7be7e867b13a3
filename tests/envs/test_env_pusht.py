"""PushT observation variants: keypoints follow the block pose and lie on the T."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("gym_pusht")

from dmzoo.envs.pusht import block_keypoints_world, pusht_local_keypoints  # noqa: E402
from dmzoo.envs.registry import get_task  # noqa: E402


def _on_tee(points_local: np.ndarray, margin: float = 4.0) -> np.ndarray:
    # The T in its body frame (gym-pusht's add_tee, scale 30): bar x in [-60, 60], y in [0, 30];
    # stem x in [-15, 15], y in [30, 120]. The drawn outline (~2 px) and the U(0, 1) jitter add a margin.
    x, y = points_local[:, 0], points_local[:, 1]
    bar = (np.abs(x) <= 60 + margin) & (y >= -margin) & (y <= 30 + margin)
    stem = (np.abs(x) <= 15 + margin) & (y >= 30 - margin) & (y <= 120 + margin)
    return bar | stem


def test_local_keypoints_are_nine_distinct_points_on_the_tee():
    kps = pusht_local_keypoints()
    assert kps.shape == (9, 2)
    assert _on_tee(kps).all()
    dists = np.linalg.norm(kps[:, None] - kps[None], axis=-1) + np.eye(9) * 1e9
    assert dists.min() > 20.0  # farthest-point sampling spreads them over the shape


def test_world_transform_is_a_rigid_motion():
    local = np.array([[1.0, 0.0], [0.0, 2.0]])
    world = block_keypoints_world(np.array([10.0, 20.0, np.pi / 2]), local)
    np.testing.assert_allclose(world, [[10.0, 21.0], [8.0, 20.0]], atol=1e-12)


def test_keypoint_observation_matches_block_pose_and_corners():
    kp_env = get_task("pusht-keypoints").make_env(max_episode_steps=5)
    corner_env = get_task("pusht-corners").make_env(max_episode_steps=5)
    obs, info = kp_env.reset(seed=3)
    corners, _ = corner_env.reset(seed=3)
    assert obs.shape == (20,) and corners.shape == (18,)
    pose = info["block_pose"]
    np.testing.assert_allclose(obs[:18].reshape(9, 2), block_keypoints_world(pose, pusht_local_keypoints()), atol=1e-6)
    np.testing.assert_allclose(obs[18:], corners[16:], atol=1e-9)  # both end with the agent position
    # the 8 corners of the same pose, mapped back to the body frame, are the T's corners
    c, s = np.cos(pose[2]), np.sin(pose[2])
    back = (corners[:16].reshape(8, 2) - pose[:2]) @ np.array([[c, -s], [s, c]])
    assert _on_tee(back, margin=1e-6).all()
    kp_env.close()
    corner_env.close()
