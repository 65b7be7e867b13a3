"""PointMaze waypoint controller and maze2d-style generator on gymnasium-robotics' real mazes."""

import numpy as np
import pytest

pytest.importorskip("gymnasium_robotics")

import gymnasium as gym  # noqa: E402
import gymnasium_robotics  # noqa: E402

from dmzoo.data.generate.pointmaze import MazeWaypointController, generate_pointmaze  # noqa: E402

gym.register_envs(gymnasium_robotics)


def test_bfs_distances_on_the_u_maze():
    env = gym.make("PointMaze_UMaze-v3")
    ctrl = MazeWaypointController(env.unwrapped.maze)
    dist = ctrl.distance_field((3, 1))
    # U maze free cells: top row (1,1)-(1,3), right column (2,3), bottom row (3,1)-(3,3).
    expected = {(3, 1): 0, (3, 2): 1, (3, 3): 2, (2, 3): 3, (1, 3): 4, (1, 2): 5, (1, 1): 6}
    for cell, d in expected.items():
        assert dist[cell] == d
    assert dist[0, 0] == -1 and dist[2, 1] == -1  # walls
    with pytest.raises(ValueError, match="wall"):
        ctrl.distance_field((2, 2))


@pytest.mark.parametrize("seed", range(4))
def test_controller_reaches_the_goal_in_the_u_maze(seed):
    env = gym.make("PointMaze_UMaze-v3", continuing_task=False, max_episode_steps=300)
    ctrl = MazeWaypointController(env.unwrapped.maze)
    # The hardest start: the far end of the U from the goal, so the path turns two corners.
    obs, _ = env.reset(seed=seed, options={"goal_cell": np.array([3, 1]), "reset_cell": np.array([1, 1])})
    for _ in range(300):
        obs, _, terminated, truncated, _ = env.step(ctrl.act(obs["observation"], obs["desired_goal"]).astype(np.float32))
        if terminated or truncated:
            break
    assert terminated, "the point did not reach the goal within 300 steps"
    assert np.linalg.norm(obs["achieved_goal"] - obs["desired_goal"]) <= 0.45


@pytest.mark.parametrize("noisy", [False, True])
def test_short_generation_gives_valid_store_with_matching_card(tmp_path, noisy):
    store = generate_pointmaze(tmp_path / "m.zarr", episodes=2, maze="umaze", noisy=noisy, episode_steps=300,
                               seed=1, progress=False)
    data, card = store.load_memory(), store.card
    assert store.num_episodes == 2 and store.num_steps == 600
    assert data["obs"].shape == (600, 4) and data["info/goal"].shape == (600, 2)
    assert np.all(np.abs(data["action"]) <= 1.0)
    # Long multi-goal episodes: time-limited, never terminal; sparse reward 1 exactly at successes.
    assert data["truncated"].sum() == 2 and not data["terminal"].any()
    np.testing.assert_array_equal(data["reward"] > 0, data["info/success"])
    returns = [data["reward"][:300].sum(), data["reward"][300:].sum()]
    assert card["return_mean"] == pytest.approx(np.mean(returns))
    assert card["goals_reached_total"] == pytest.approx(sum(returns))
    assert card["goals_reached_mean"] >= 2  # measured: 300 steps hold 4-6 goals in the U maze
    # The recorded goal is the one in force: it changes on the step right after each success.
    goal, success = data["info/goal"][:300], data["info/success"][:300]
    changed = np.any(goal[1:] != goal[:-1], axis=1)
    np.testing.assert_array_equal(changed, success[:-1])
    assert card["action_noise_std"] == (0.5 if noisy else 0.0)
    # Observed velocity is the finite difference of position (dt = 0.01 s per step), up to wall contacts.
    vel = (data["obs"][1:300, :2] - data["obs"][:299, :2]) / 0.01
    assert np.median(np.abs(vel - data["obs"][1:300, 2:])) < 0.2


@pytest.mark.parametrize("env_id", ["PointMaze_Medium-v3", "PointMaze_Large-v3"])
def test_controller_reaches_random_goals_in_larger_mazes(env_id):
    env = gym.make(env_id, continuing_task=False, max_episode_steps=1000)
    ctrl = MazeWaypointController(env.unwrapped.maze)
    for seed in range(3):
        obs, _ = env.reset(seed=seed)
        for _ in range(1000):
            obs, _, terminated, truncated, _ = env.step(ctrl.act(obs["observation"], obs["desired_goal"]).astype(np.float32))
            if terminated or truncated:
                break
        # Measured over seeds 0-19: every goal reached, in 104 (Medium) / 166 (Large) steps on average.
        assert terminated, f"{env_id} seed {seed}: goal not reached in 1000 steps"
