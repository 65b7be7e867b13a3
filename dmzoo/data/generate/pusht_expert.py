"""A scripted PushT expert: a planner over push primitives checked in a copy of the physics.

gym-pusht ships no demonstrations and no expert. This planner plays the role of the human
demonstrator of diffusion_policy: at each decision it enumerates push primitives (walk around
the block to a contact point on one of the T's edges, then push through it along a direction and
distance), simulates every candidate in a private pymunk space that mirrors the environment's,
and executes the one that leaves the block closest to the goal pose. The block is quasi-static
(the space's damping of 0 removes all velocity every step), so a simulated push predicts the real
one closely, and re-planning after every primitive corrects the small differences.

Actions are target positions for the agent, exactly as the environment takes them, moved at a
bounded speed so the trajectories are smooth like teleoperated ones.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import shapely.geometry as sg

# Geometry of gym-pusht's T (scale 30, length 4) in the block's local frame, and its agent.
T_RECTS: tuple[tuple[float, float, float, float], ...] = (
    (-60.0, 0.0, 60.0, 30.0),  # crossbar: x0, y0, x1, y1
    (-15.0, 30.0, 15.0, 120.0),  # stem
)
AGENT_RADIUS = 15.0
GOAL_POSE = np.array([256.0, 256.0, math.pi / 4])
ARENA_LOW, ARENA_HIGH = 25.0, 487.0  # agent centre stays clear of the walls at 5 and 506

# Contact points on the T's outline (local frame) with the outward normal of their edge.
_CONTACTS: tuple[tuple[float, float, float, float], ...] = tuple(
    [(x, 0.0, 0.0, -1.0) for x in (-50.0, -25.0, 0.0, 25.0, 50.0)]  # top of the crossbar
    + [(60.0, 15.0, 1.0, 0.0), (-60.0, 15.0, -1.0, 0.0)]  # crossbar ends
    + [(x, 30.0, 0.0, 1.0) for x in (-50.0, -28.0, 28.0, 50.0)]  # crossbar underside
    + [(15.0, y, 1.0, 0.0) for y in (50.0, 80.0, 110.0)]  # stem, right side
    + [(-15.0, y, -1.0, 0.0) for y in (50.0, 80.0, 110.0)]  # stem, left side
    + [(0.0, 120.0, 0.0, 1.0)]  # stem end
)


def _farthest_point_keypoints(n: int = 9, spacing: float = 2.0) -> np.ndarray:
    """``n`` points spread over the T's area by farthest-point sampling of a regular grid.

    The planner's cost is the mean distance of these points to their goal positions: one number
    that weighs position and orientation errors by how far they move the T's area. (The dataset's
    keypoint observation uses the evaluation task's points, see :mod:`dmzoo.data.generate.pusht`.)
    """
    pts = []
    for x0, y0, x1, y1 in T_RECTS:
        xs = np.arange(x0 + spacing / 2, x1, spacing)
        ys = np.arange(y0 + spacing / 2, y1, spacing)
        pts.append(np.stack(np.meshgrid(xs, ys), -1).reshape(-1, 2))
    grid = np.concatenate(pts)
    # Start from the point nearest the T's centroid so the result does not depend on grid order.
    centroid = grid.mean(0)
    chosen = [int(np.argmin(np.linalg.norm(grid - centroid, axis=1)))]
    dist = np.linalg.norm(grid - grid[chosen[0]], axis=1)
    for _ in range(n - 1):
        nxt = int(np.argmax(dist))
        chosen.append(nxt)
        dist = np.minimum(dist, np.linalg.norm(grid - grid[nxt], axis=1))
    return grid[chosen]


KEYPOINTS_LOCAL: np.ndarray = _farthest_point_keypoints()


def _rot(theta: float) -> np.ndarray:
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s], [s, c]])


def block_keypoints(pose: np.ndarray, local: np.ndarray = KEYPOINTS_LOCAL) -> np.ndarray:
    """World coordinates ``(K, 2)`` of local block points for a block pose ``(x, y, angle)``.

    The pose is gym-pusht's: the body origin's position and the body angle, so this matches
    ``PushTEnv.get_keypoints`` for the T's corners.
    """
    pose = np.asarray(pose, dtype=np.float64)
    return local @ _rot(float(pose[2])).T + pose[:2]


def pose_error(pose: np.ndarray, goal: np.ndarray = GOAL_POSE) -> float:
    """Mean distance in pixels between the block's keypoints at ``pose`` and at ``goal``."""
    return float(np.linalg.norm(block_keypoints(pose) - block_keypoints(goal), axis=1).mean())


def block_polygon(pose: np.ndarray) -> sg.Polygon:
    """The T's outline at ``pose`` as one shapely polygon."""
    rot, p = _rot(float(pose[2])), np.asarray(pose[:2], dtype=np.float64)
    parts = []
    for x0, y0, x1, y1 in T_RECTS:
        corners = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]]) @ rot.T + p
        parts.append(sg.Polygon(corners))
    return parts[0].union(parts[1])


_GOAL_POLYGON = block_polygon(GOAL_POSE)


def goal_coverage(pose: np.ndarray) -> float:
    """Fraction of the goal area the block covers at ``pose`` (gym-pusht's ``coverage``)."""
    return float(block_polygon(pose).intersection(_GOAL_POLYGON).area / _GOAL_POLYGON.area)


@dataclass
class SimState:
    """Everything that evolves in PushT's physics: agent and block position and velocity."""

    agent_pos: tuple[float, float]
    agent_vel: tuple[float, float]
    block_pos: tuple[float, float]
    block_angle: float
    block_vel: tuple[float, float]
    block_ang_vel: float

    @property
    def block_pose(self) -> np.ndarray:
        return np.array([self.block_pos[0], self.block_pos[1], self.block_angle])


def read_state(env: object) -> SimState:
    """The physical state of an (unwrapped) ``gym_pusht`` ``PushTEnv``."""
    a, b = env.agent, env.block  # type: ignore[attr-defined]
    return SimState(tuple(a.position), tuple(a.velocity), tuple(b.position), float(b.angle),
                    tuple(b.velocity), float(b.angular_velocity))


class PushTSim:
    """A private pymunk space built like gym-pusht's, to try candidate actions in.

    Walls, agent and T are made by gym-pusht's own ``PushTEnv`` builders with the values of its
    ``_setup``, so shapes, masses and friction are the environment's. The contact-counting
    collision handler of ``_setup`` is left out: it only feeds ``info`` and costs a third of the
    simulation time.
    """

    def __init__(self) -> None:
        import pymunk
        from gym_pusht.envs.pusht import PushTEnv

        self.space = pymunk.Space()
        self.space.gravity = 0, 0
        self.space.damping = 0.0  # PushTEnv's default: bodies keep no velocity between steps
        self.space.add(*[PushTEnv.add_segment(self.space, a, b, 2) for a, b in
                         (((5, 506), (5, 5)), ((5, 5), (506, 5)), ((506, 5), (506, 506)), ((5, 506), (506, 506)))])
        self.agent = PushTEnv.add_circle(self.space, (256, 400), AGENT_RADIUS)
        self.block, _ = PushTEnv.add_tee(self.space, (256, 300), 0)
        self.k_p, self.k_v = 100.0, 20.0  # PushTEnv's PD gains
        self.dt = 0.01
        self.substeps = 10  # 0.1 s control period at dt = 0.01

    def set_state(self, s: SimState) -> None:
        """Restore a state. The angle is set before the position: pymunk rotates a body about its
        centre of gravity, which for the T is not the body origin."""
        self.agent.position, self.agent.velocity = s.agent_pos, s.agent_vel
        self.block.angle = s.block_angle
        self.block.position = s.block_pos
        self.block.velocity, self.block.angular_velocity = s.block_vel, s.block_ang_vel
        self.space.reindex_shapes_for_body(self.block)

    def get_state(self) -> SimState:
        return read_state(self)

    def step(self, target: np.ndarray) -> None:
        """One control step: the environment's PD law on the agent for 0.1 s of physics."""
        tx, ty = float(target[0]), float(target[1])
        agent, dt, kp, kv = self.agent, self.dt, self.k_p, self.k_v
        for _ in range(self.substeps):
            px, py = agent.position
            vx, vy = agent.velocity
            agent.velocity = (vx + (kp * (tx - px) - kv * vx) * dt, vy + (kp * (ty - py) - kv * vy) * dt)
            self.space.step(dt)


def _clip_arena(p: np.ndarray) -> np.ndarray:
    return np.clip(p, ARENA_LOW, ARENA_HIGH)


def _interpolate(start: np.ndarray, waypoints: list[np.ndarray], step: float) -> list[np.ndarray]:
    """Targets along a polyline, at most ``step`` pixels apart (the agent's speed limit)."""
    out: list[np.ndarray] = []
    cur = np.asarray(start, dtype=np.float64)
    for wp in waypoints:
        seg = wp - cur
        n = max(1, int(math.ceil(np.linalg.norm(seg) / step)))
        out.extend(cur + seg * (i / n) for i in range(1, n + 1))
        cur = wp
    return out


class PushTExpert:
    """Closed-loop PushT expert. Call :meth:`reset` with the env, then :meth:`act` every step.

    Args:
        approach_speed: pixels per step when walking to a contact point.
        push_speed: pixels per step while pushing (slower, so contacts stay stable).
        step_cost: cost in pixels of keypoint error charged per control step a primitive takes,
            which trades a slightly better push against a much longer walk.
        success_margin: near the goal, a primitive whose simulation covers more than this fraction
            of the goal (the task's threshold is 0.95; the margin absorbs simulation error) ends
            there and is preferred to all others, the shortest first. Without it the planner
            hovers just below the threshold polishing keypoint error.
        rng: used only to break ties between equally good primitives, for diverse demonstrations.
    """

    def __init__(self, approach_speed: float = 25.0, push_speed: float = 8.0, step_cost: float = 0.15,
                 success_margin: float = 0.957, rng: np.random.Generator | None = None) -> None:
        if approach_speed <= 0 or push_speed <= 0:
            raise ValueError(f"speeds must be > 0, got approach_speed={approach_speed}, push_speed={push_speed}")
        self.approach_speed, self.push_speed, self.step_cost = approach_speed, push_speed, step_cost
        self.success_margin = success_margin
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self.sim = PushTSim()
        self._plan: list[np.ndarray] = []
        self._env: object | None = None

    def reset(self, env: object) -> None:
        """Attach to an environment (wrapped or not) at the start of an episode."""
        self._env = getattr(env, "unwrapped", env)
        self._plan = []

    # -- primitives -----------------------------------------------------------------------------
    def _approach(self, agent: np.ndarray, target: np.ndarray, pose: np.ndarray,
                  poly: sg.Polygon) -> list[np.ndarray]:
        """Targets that walk the agent to ``target`` without touching the block if possible:
        straight when the straight line is clear, else out to a circle around the block, along it,
        and in."""
        clearance = poly.buffer(AGENT_RADIUS + 1.0)
        if not clearance.intersects(sg.LineString([agent, target])):
            return _interpolate(agent, [target], self.approach_speed)
        cog = block_keypoints(pose, np.array([[0.0, 45.0]]))[0]
        radius = 105.0
        a0 = math.atan2(agent[1] - cog[1], agent[0] - cog[0])
        a1 = math.atan2(target[1] - cog[1], target[0] - cog[0])
        da = (a1 - a0 + math.pi) % (2 * math.pi) - math.pi
        n_arc = max(1, int(abs(da) * radius / self.approach_speed))
        wps = [_clip_arena(cog + radius * np.array([math.cos(a0 + da * i / n_arc), math.sin(a0 + da * i / n_arc)]))
               for i in range(n_arc + 1)]
        return _interpolate(agent, wps + [target], self.approach_speed)

    def _candidates(self, state: SimState) -> list[tuple[float, list[np.ndarray]]]:
        """Simulate every primitive from ``state``; returns (cost, targets) pairs."""
        pose = state.block_pose
        err0 = pose_error(pose)
        poly = block_polygon(pose)
        rot = _rot(float(pose[2]))
        agent = np.array(state.agent_pos)
        # Push distances scale with the remaining error so the expert makes fine corrections near
        # the goal and long pushes far from it.
        lengths = sorted({float(np.clip(f * err0, 2.0, 90.0)) for f in (0.3, 0.7, 1.2, 2.0)})
        offsets = (-0.6, -0.3, 0.0, 0.3, 0.6)
        out: list[tuple[float, list[np.ndarray]]] = []
        sim = self.sim
        for cx, cy, nx, ny in _CONTACTS:
            c_world = rot @ np.array([cx, cy]) + pose[:2]
            n_world = rot @ np.array([nx, ny])
            start = c_world + n_world * (AGENT_RADIUS + 4.0)
            if np.any(start < ARENA_LOW) or np.any(start > ARENA_HIGH):
                continue
            approach = self._approach(agent, start, pose, poly)
            sim.set_state(state)
            for t in approach:
                sim.step(t)
            reached = sim.get_state()
            for off in offsets:
                d = _rot(off) @ (-n_world)
                for length in lengths:
                    end = _clip_arena(start + d * (length + 4.0))
                    push = _interpolate(start, [end], self.push_speed)
                    push += [end, end]  # let the lagging agent arrive at the end of the push
                    sim.set_state(reached)
                    done_at = None
                    for k, t in enumerate(push):
                        sim.step(t)
                        # Coverage (a polygon intersection) is only worth computing near the goal.
                        if err0 < 15.0:
                            pose_k = sim.get_state().block_pose
                            if pose_error(pose_k) < 6.0 and goal_coverage(pose_k) > self.success_margin:
                                done_at = k
                                break
                    if done_at is not None:
                        plan = approach + push[:done_at + 1]
                        out.append((-1000.0 + len(plan), plan))
                        continue
                    err = pose_error(sim.get_state().block_pose)
                    steps = len(approach) + len(push)
                    out.append((err + self.step_cost * steps, approach + push))
        return out

    def _replan(self) -> None:
        state = read_state(self._env)
        cands = self._candidates(state)
        if not cands:  # the block is jammed against walls on every side: nudge towards the centre
            self._plan = _interpolate(np.array(state.agent_pos), [np.array([256.0, 256.0])], self.approach_speed)
            return
        costs = np.array([c for c, _ in cands])
        # Ties within a fraction of a pixel are broken at random for diverse demonstrations.
        near = np.flatnonzero(costs <= costs.min() + 0.25)
        self._plan = list(cands[int(self.rng.choice(near))][1])

    def act(self) -> np.ndarray:
        """The next action (agent target position, float32 (2,)) for the attached environment."""
        if self._env is None:
            raise ValueError("PushTExpert.act called before reset(env)")
        if not self._plan:
            self._replan()
        return np.asarray(self._plan.pop(0), dtype=np.float32)
