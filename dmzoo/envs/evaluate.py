"""Seeded, vectorised evaluation of an agent on a registered task.

Episode ``i`` of an evaluation with seed ``S`` is always reset with :func:`episode_seed` ``(S, i)``,
whichever parallel env or DDP rank runs it; an env that finishes takes the next unassigned episode.
So results do not depend on ``num_envs`` or the number of ranks (for an agent whose actions for
one env do not depend on the others), every episode index is run exactly once, and episodes cut
short by the end of the evaluation cannot bias it: an env with no episode left keeps stepping a
padding episode whose result is discarded.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode

from dmzoo.envs.agent import Agent
from dmzoo.envs.registry import Task, get_task
from dmzoo.envs.scores import EpisodeRecord
from dmzoo.envs.video import EpisodeVideo
from dmzoo.envs.wrappers import ActionChunk, EpisodeStatistics, ObservationHistory, UnnormalizeAction


def episode_seed(seed: int, episode: int) -> int:
    """The reset seed of episode ``episode`` in an evaluation seeded with ``seed`` (a 32-bit int)."""
    return int(np.random.SeedSequence([int(seed), int(episode)]).generate_state(1)[0])


def _padding_seed(seed: int, env_index: int) -> int:
    # distinct from every episode seed's entropy ([seed, i] with i >= 0): a third word marks padding.
    return int(np.random.SeedSequence([int(seed), int(env_index), 1]).generate_state(1)[0])


def make_eval_env(
    task: Task | str,
    n_obs_steps: int | None = None,
    n_action_steps: int | None = None,
    action_unnormalize: Callable[[np.ndarray], np.ndarray] | None = None,
    max_episode_steps: int | None = None,
    video_dir: str | Path | None = None,
    video_episodes: int = 1,
    video_prefix: str | None = None,
) -> gym.Env:
    """One evaluation env: task env + episode statistics (+ video) (+ unnormalise) + history + chunk."""
    task = get_task(task)
    env = task.make_env(render_mode="rgb_array" if video_dir is not None else None, max_episode_steps=max_episode_steps)
    env = EpisodeStatistics(env, task.step_metrics)
    if video_dir is not None and video_episodes > 0:
        env = EpisodeVideo(env, video_dir, prefix=video_prefix or task.name, max_episodes=video_episodes)
    if action_unnormalize is not None:
        env = UnnormalizeAction(env, action_unnormalize)
    if n_obs_steps is not None:
        env = ObservationHistory(env, n_obs_steps)
    if n_action_steps is not None:
        env = ActionChunk(env, n_action_steps)
    return env


@dataclass
class EvalResult:
    """Per-episode records (sorted by episode index) and the summary of one evaluation."""

    task: str
    records: list[EpisodeRecord]
    summary: dict[str, float]
    config: dict[str, Any] = field(default_factory=dict)


def _dist_info(distributed: bool | None) -> tuple[int, int]:
    import torch.distributed as dist

    if distributed is False or not (dist.is_available() and dist.is_initialized()):
        return 0, 1
    return dist.get_rank(), dist.get_world_size()


def _to_numpy(action: Any) -> np.ndarray:
    if hasattr(action, "detach"):
        action = action.detach().cpu().numpy()
    return np.asarray(action)


def _episode_info(infos: dict[str, Any], i: int) -> dict[str, Any]:
    ep = infos.get("episode")
    if ep is None or not bool(ep.get("_return", np.zeros(i + 1, bool))[i]):
        raise RuntimeError(f"env {i} ended an episode without an episode record; is EpisodeStatistics missing?")
    metrics = {}
    nested = ep.get("metrics", {})
    for key, values in nested.items():
        if not key.startswith("_") and bool(nested[f"_{key}"][i]):
            metrics[key] = float(values[i])
    return {
        "return": float(ep["return"][i]),
        "length": int(ep["length"][i]),
        "terminated": bool(ep["terminated"][i]),
        "truncated": bool(ep["truncated"][i]),
        "success": bool(ep["success"][i]),
        "seed": int(ep["seed"][i]),
        "metrics": metrics,
    }


def evaluate(
    agent: Agent,
    task: Task | str,
    episodes: int = 10,
    num_envs: int = 1,
    seed: int = 0,
    *,
    vectorization: str = "sync",
    n_obs_steps: int | None = None,
    n_action_steps: int | None = None,
    action_unnormalize: Callable[[np.ndarray], np.ndarray] | None = None,
    max_episode_steps: int | None = None,
    video_dir: str | Path | None = None,
    video_episodes: int = 1,
    progress: bool = False,
    confidence: float = 0.95,
    device: Any = "cpu",
    distributed: bool | None = None,
) -> EvalResult:
    """Run ``episodes`` seeded episodes of ``task`` with ``num_envs`` parallel envs per rank.

    Args:
        agent: see :class:`dmzoo.envs.agent.Agent`; its ``n_obs_steps`` / ``n_action_steps``
            attributes are used when the arguments are ``None``.
        vectorization: ``"sync"`` (default; faster on few cores) or ``"async"`` (one process per env).
        action_unnormalize: maps the agent's normalised actions to the env's (the model's normaliser).
        video_dir: if given, rank 0's first env records its first ``video_episodes`` episodes there.
        device: where the metric state lives for the cross-rank reduction (the model's device
            under NCCL).
        distributed: ``None`` splits episodes over ranks when ``torch.distributed`` is initialised;
            ``False`` evaluates everything locally.

    Returns:
        An :class:`EvalResult`; with several ranks, every rank gets all records and the same summary.
    """
    task = get_task(task)
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    if num_envs < 1:
        raise ValueError(f"num_envs must be >= 1, got {num_envs}")
    if vectorization not in ("sync", "async"):
        raise ValueError(f"vectorization must be 'sync' or 'async', got {vectorization!r}")
    if n_obs_steps is None:
        n_obs_steps = getattr(agent, "n_obs_steps", None)
    if n_action_steps is None:
        n_action_steps = getattr(agent, "n_action_steps", None)
    rank, world = _dist_info(distributed)

    todo = deque(range(rank, episodes, world))  # this rank's disjoint share
    k = min(num_envs, len(todo))  # 0 when there are more ranks than episodes

    def env_fn(index: int) -> Callable[[], gym.Env]:
        record = video_dir is not None and rank == 0 and index == 0
        return lambda: make_eval_env(
            task, n_obs_steps, n_action_steps, action_unnormalize, max_episode_steps,
            video_dir if record else None, video_episodes,
        )

    records: list[EpisodeRecord] = []
    latency_ms, calls = 0.0, 0
    if k > 0:
        latency_ms, calls = _run_episodes(
            agent, task, [env_fn(i) for i in range(k)], todo, seed, vectorization, n_action_steps, records,
            progress and rank == 0, world, episodes,
        )

    # torchmetrics (and torch) are imported here, not at module import: listing tasks stays fast
    from dmzoo.envs.metrics import EpisodeMetrics

    # with distributed=False under an initialised process group, each rank ran every episode itself
    metric = EpisodeMetrics(confidence=confidence, sync_on_compute=world > 1).to(device)
    metric.update(records, latency_ms, calls)
    summary = metric.compute()
    records = _gather_records(records, world)
    config = {
        "episodes": episodes, "num_envs": num_envs, "seed": seed, "vectorization": vectorization,
        "n_obs_steps": n_obs_steps, "n_action_steps": n_action_steps, "world_size": world,
        "max_episode_steps": max_episode_steps or task.max_episode_steps,
    }
    return EvalResult(task=task.name, records=records, summary=summary, config=config)


def _run_episodes(
    agent: Agent,
    task: Task,
    fns: list[Callable[[], gym.Env]],
    todo: deque[int],
    seed: int,
    vectorization: str,
    n_action_steps: int | None,
    records: list[EpisodeRecord],
    progress: bool,
    world: int,
    total: int,
) -> tuple[float, int]:
    """Step ``len(fns)`` envs until every episode in ``todo`` is recorded; returns (act ms, act calls)."""
    k = len(fns)
    if vectorization == "sync":
        envs: gym.vector.VectorEnv = gym.vector.SyncVectorEnv(fns, autoreset_mode=AutoresetMode.DISABLED)
    else:
        envs = gym.vector.AsyncVectorEnv(fns, autoreset_mode=AutoresetMode.DISABLED)
    latency_ms, calls = 0.0, 0
    bar = None
    if progress:
        from tqdm.auto import tqdm

        # rank 0 sees only its own episodes; the other ranks progress at about the same rate
        bar = tqdm(total=total, desc=f"eval {task.name}", unit="ep")

    assigned: list[int | None] = [None] * k

    def next_seed(i: int) -> int:
        assigned[i] = todo.popleft() if todo else None
        return episode_seed(seed, assigned[i]) if assigned[i] is not None else _padding_seed(seed, i)

    try:
        obs, _ = envs.reset(seed=[next_seed(i) for i in range(k)])
        reset = getattr(agent, "reset", None)
        if callable(reset):
            reset(np.ones(k, dtype=bool))
        while any(a is not None for a in assigned):
            t0 = time.perf_counter()
            action = _to_numpy(agent.act(obs))
            latency_ms += (time.perf_counter() - t0) * 1000.0
            calls += 1
            action = _check_action(action, envs.single_action_space.shape, k, n_action_steps)
            obs, _, terminated, truncated, infos = envs.step(action)
            done = np.logical_or(terminated, truncated)
            if not done.any():
                continue
            seeds: list[int | None] = [None] * k
            for i in np.flatnonzero(done):
                if assigned[i] is not None:
                    info = _episode_info(infos, i)
                    expected = episode_seed(seed, assigned[i])
                    if info["seed"] != expected:
                        raise RuntimeError(f"env {i} reported seed {info['seed']} for episode {assigned[i]}, expected {expected}")
                    rec = EpisodeRecord(
                        episode=assigned[i], seed=expected, episode_return=info["return"], length=info["length"],
                        terminated=info["terminated"], truncated=info["truncated"], success=info["success"],
                        metrics=info["metrics"],
                    )
                    rec.score = task.score_episode(rec)
                    records.append(rec)
                    if bar is not None:
                        bar.update(min(world, total - bar.n))
                seeds[i] = next_seed(int(i))
            if any(a is not None for a in assigned):
                obs, _ = envs.reset(seed=seeds, options={"reset_mask": done})
                if callable(reset):
                    reset(done.copy())
    finally:
        envs.close()
        if bar is not None:
            bar.close()

    return latency_ms, calls


def _check_action(action: np.ndarray, space_shape: tuple[int, ...], k: int, n_action_steps: int | None) -> np.ndarray:
    """The agent's actions as the vector env takes them, or a ValueError naming the shapes."""
    expected = (k, *space_shape)
    longer_chunk = (
        n_action_steps is not None
        and action.ndim == len(expected)
        and action.shape[0] == k
        and action.shape[2:] == expected[2:]
        and action.shape[1] > n_action_steps
    )
    if longer_chunk:
        action = action[:, :n_action_steps]  # a longer planned chunk: execute its first Ta steps
    if action.shape != expected:
        chunked = n_action_steps is None and action.ndim > len(expected)
        hint = " (set n_action_steps for action chunks)" if chunked else ""
        raise ValueError(f"agent returned actions of shape {action.shape}, expected {expected}{hint}")
    return action


def _gather_records(records: list[EpisodeRecord], world: int) -> list[EpisodeRecord]:
    if world > 1:
        import torch.distributed as dist

        parts: list[Any] = [None] * world
        dist.all_gather_object(parts, records)
        records = [r for part in parts for r in part]
    return sorted(records, key=lambda r: r.episode)
