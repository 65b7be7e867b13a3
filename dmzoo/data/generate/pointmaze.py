"""PointMaze datasets in the style of D4RL maze2d, from a waypoint controller on the real maze.

gymnasium-robotics ships no controller. :class:`MazeWaypointController` runs a breadth-first
search over the maze's free cells from the goal's cell; the point is steered by a PD law towards
the centre of the next cell on a shortest path, and towards the goal itself once in the goal's
cell. Two neighbouring free cells form a rectangle of free space, so the straight line to the next
centre never cuts a wall corner.

Like maze2d, an episode is long and holds many goals: the environment runs as a continuing task
whose goal is re-drawn each time the point reaches it (within 0.45), and the episode is cut by the
time limit (``truncated``, never ``terminal``). ``obs`` is ``[x, y, vx, vy]``; ``info/goal`` is
the goal in force at every step and ``info/success`` marks the steps at which it was reached.
"""

from __future__ import annotations

from collections import deque
from pathlib import Path

import numpy as np

from dmzoo.data.generate.common import Episode, write_dataset
from dmzoo.data.store import EpisodeStore

MAZE_ENV_IDS = {"umaze": "PointMaze_UMaze-v3", "medium": "PointMaze_Medium-v3", "large": "PointMaze_Large-v3"}
# maze2d's episode lengths grow with the maze; these give every episode several goals.
DEFAULT_EPISODE_STEPS = {"umaze": 1000, "medium": 1000, "large": 1000}


class MazeWaypointController:
    """Shortest-path waypoint controller with a PD law for a gymnasium-robotics ``Maze``.

    Args:
        maze: the environment's ``Maze`` object (``env.unwrapped.maze``): map and cell geometry.
        p_gain, d_gain: PD gains on position error and velocity; the force is clipped to [-1, 1].
    """

    def __init__(self, maze: object, p_gain: float = 10.0, d_gain: float = 1.0) -> None:
        self.maze = maze
        self.grid = np.asarray([[1 if c == 1 else 0 for c in row] for row in maze.maze_map])  # type: ignore[attr-defined]
        self.p_gain, self.d_gain = p_gain, d_gain
        self._field_goal: tuple[int, int] | None = None
        self._dist: np.ndarray | None = None

    def cell(self, xy: np.ndarray) -> tuple[int, int]:
        """The (row, column) of the cell containing ``xy``."""
        i, j = self.maze.cell_xy_to_rowcol(np.asarray(xy))  # type: ignore[attr-defined]
        return int(np.clip(i, 0, self.grid.shape[0] - 1)), int(np.clip(j, 0, self.grid.shape[1] - 1))

    def distance_field(self, goal_cell: tuple[int, int]) -> np.ndarray:
        """Breadth-first cell distances to ``goal_cell`` (-1 for walls and unreachable cells)."""
        if goal_cell == self._field_goal and self._dist is not None:
            return self._dist
        if self.grid[goal_cell] == 1:
            raise ValueError(f"goal cell {goal_cell} is a wall")
        dist = -np.ones(self.grid.shape, dtype=np.int64)
        dist[goal_cell] = 0
        queue = deque([goal_cell])
        while queue:
            i, j = queue.popleft()
            for di, dj in ((1, 0), (-1, 0), (0, 1), (0, -1)):
                n = (i + di, j + dj)
                if 0 <= n[0] < dist.shape[0] and 0 <= n[1] < dist.shape[1] and self.grid[n] == 0 and dist[n] < 0:
                    dist[n] = dist[i, j] + 1
                    queue.append(n)
        self._field_goal, self._dist = goal_cell, dist
        return dist

    def waypoint(self, xy: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """The point to steer to: the next cell centre on a shortest path, or the goal itself."""
        here, goal_cell = self.cell(xy), self.cell(goal)
        if here == goal_cell:
            return np.asarray(goal, dtype=np.float64)
        dist = self.distance_field(goal_cell)
        if dist[here] < 0:  # numerically inside a wall cell: head for the nearest free neighbour
            best = min(((i, j) for i in range(dist.shape[0]) for j in range(dist.shape[1]) if dist[i, j] >= 0),
                       key=lambda c: np.linalg.norm(self.maze.cell_rowcol_to_xy(np.array(c)) - xy))  # type: ignore[attr-defined]
            return self.maze.cell_rowcol_to_xy(np.array(best))  # type: ignore[attr-defined]
        i, j = here
        nbrs = [(i + di, j + dj) for di, dj in ((1, 0), (-1, 0), (0, 1), (0, -1))]
        nbrs = [n for n in nbrs if 0 <= n[0] < dist.shape[0] and 0 <= n[1] < dist.shape[1] and 0 <= dist[n] < dist[here]]
        nxt = nbrs[0]
        if dist[nxt] == 0:
            return np.asarray(goal, dtype=np.float64)
        return self.maze.cell_rowcol_to_xy(np.array(nxt))  # type: ignore[attr-defined]

    def act(self, obs: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """Force for observation ``[x, y, vx, vy]`` towards ``goal``, clipped to [-1, 1]."""
        obs = np.asarray(obs, dtype=np.float64)
        target = self.waypoint(obs[:2], goal)
        force = self.p_gain * (target - obs[:2]) - self.d_gain * obs[2:4]
        return np.clip(force, -1.0, 1.0)


def make_pointmaze_env(maze: str, episode_steps: int) -> object:
    """A continuing, goal-resampling PointMaze env (sparse reward) cut at ``episode_steps``."""
    if maze not in MAZE_ENV_IDS:
        raise ValueError(f"maze must be one of {sorted(MAZE_ENV_IDS)}, got {maze!r}")
    import gymnasium as gym
    import gymnasium_robotics

    gym.register_envs(gymnasium_robotics)
    return gym.make(MAZE_ENV_IDS[maze], continuing_task=True, reset_target=True, max_episode_steps=episode_steps)


def rollout_pointmaze_episode(env: object, controller: MazeWaypointController, seed: int, episode_steps: int,
                              noise_std: float = 0.0, rng: np.random.Generator | None = None) -> Episode:
    """One long multi-goal episode; Gaussian action noise of ``noise_std`` if > 0 (clipped to the box)."""
    rng = rng if rng is not None else np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)  # type: ignore[attr-defined]
    rows: dict[str, list] = {k: [] for k in ("obs", "action", "reward", "terminal", "truncated", "goal", "success")}
    maze_env = env.unwrapped  # type: ignore[attr-defined]
    for t in range(episode_steps):
        # The goal in force now: the env re-draws it inside the step that reaches it, after building
        # that step's observation, so obs["desired_goal"] lags one step behind a new goal.
        goal = np.array(maze_env.goal, dtype=np.float64)
        action = controller.act(obs["observation"], goal)
        if noise_std > 0:
            action = np.clip(action + rng.normal(0.0, noise_std, size=2), -1.0, 1.0)
        rows["obs"].append(obs["observation"])
        rows["goal"].append(goal)
        obs, reward, terminated, truncated, info = env.step(action.astype(np.float32))  # type: ignore[attr-defined]
        rows["action"].append(action)
        rows["reward"].append(float(reward))
        rows["terminal"].append(bool(terminated))
        rows["truncated"].append(bool(truncated or t == episode_steps - 1) and not terminated)
        rows["success"].append(bool(info.get("success", reward > 0)))
        if terminated or truncated:
            break
    return {
        "obs": np.asarray(rows["obs"], dtype=np.float32),
        "action": np.asarray(rows["action"], dtype=np.float32),
        "reward": np.asarray(rows["reward"], dtype=np.float32),
        "terminal": np.asarray(rows["terminal"], dtype=bool),
        "truncated": np.asarray(rows["truncated"], dtype=bool),
        "info/goal": np.asarray(rows["goal"], dtype=np.float32),
        "info/success": np.asarray(rows["success"], dtype=bool),
    }


def _goals_card(store: EpisodeStore) -> dict[str, float]:
    """Goals reached per episode, counted from the goal changes (each reached goal is re-drawn at
    once; one reached on an episode's last step shows no change and is counted from its flag)."""
    ends = store.episode_ends
    starts = np.concatenate([[0], ends[:-1]])
    goal = np.asarray(store.array("info/goal")[:])
    success = np.asarray(store.array("info/success")[:]).astype(bool)
    reached = []
    for s, e in zip(starts, ends):
        changes = int(np.any(goal[s + 1:e] != goal[s:e - 1], axis=1).sum())
        reached.append(changes + int(success[e - 1]))  # the last goal may be reached on the final step
    steps_success = float(success.mean())
    return {"goals_reached_mean": float(np.mean(reached)), "goals_reached_total": int(np.sum(reached)),
            "fraction_of_steps_at_goal": steps_success}


def generate_pointmaze(out: str | Path, episodes: int = 1000, *, maze: str = "umaze", noisy: bool = False,
                       noise_std: float = 0.5, episode_steps: int | None = None, seed: int = 0,
                       resume: bool = True, overwrite: bool = False, progress: bool = True) -> EpisodeStore:
    """Generate ``episodes`` long multi-goal PointMaze episodes into a store at ``out``.

    ``noisy`` adds Gaussian action noise of std ``noise_std`` (the controller still corrects it).
    Episode ``i`` resets the environment with seed ``seed + i``.
    """
    steps = episode_steps if episode_steps is not None else DEFAULT_EPISODE_STEPS.get(maze, 1000)
    if steps <= 0:
        raise ValueError(f"episode_steps must be positive, got {steps}")
    env = make_pointmaze_env(maze, steps)
    controller = MazeWaypointController(env.unwrapped.maze)  # type: ignore[attr-defined]
    std = noise_std if noisy else 0.0

    def make(i: int) -> Episode:
        return rollout_pointmaze_episode(env, controller, seed + i, steps, std, np.random.default_rng([seed, i]))

    card = {
        "dataset": f"pointmaze_{maze}" + ("_noisy" if noisy else ""),
        "env_id": MAZE_ENV_IDS[maze],
        "env_kwargs": {"continuing_task": True, "reset_target": True, "max_episode_steps": steps},
        "policy": "BFS-over-cells waypoint controller with PD law "
                  "(dmzoo.data.generate.pointmaze.MazeWaypointController, p_gain=10, d_gain=1)",
        "action_noise_std": std,
        "obs_description": "[x, y, vx, vy]; goal in info/goal",
        "reward": "sparse: 1 within 0.45 of the goal",
        "seed": seed,
        "episode_steps": steps,
    }
    try:
        return write_dataset(out, make, episodes=episodes, card=card, card_extra=_goals_card,
                             attrs={"source": "generated", "env_id": MAZE_ENV_IDS[maze], "generator": "pointmaze"},
                             resume=resume, overwrite=overwrite, desc=f"pointmaze[{maze}]", progress=progress)
    finally:
        env.close()  # type: ignore[attr-defined]
