"""Augmented random search (ARS V2-t, Mania et al. 2018) with a linear policy on MuJoCo locomotion.

Why ARS: on CPU it trains a Hopper policy to expert level in minutes, where SAC needs most of an
hour, and a linear policy's snapshots along the way give the "medium" and "expert" behaviour
policies that D4RL-style datasets are rolled out from. The search's own perturbed rollouts are
the "replay" data.

The policy is ``a = clip(M (s - mu) / sigma, -1, 1)`` with running observation statistics
(mu, sigma) updated from every rollout. Each iteration evaluates ``n_directions`` antithetic
perturbations of ``M``, keeps the ``top`` best directions, and steps along their
reward-weighted sum scaled by the standard deviation of the rewards used. During search the
alive bonus is subtracted from each step's reward (``reward_shift``) so the policy cannot
profit from standing still; reported returns are always the environment's own.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np


@dataclass
class LinearPolicy:
    """A linear policy with frozen observation normalisation."""

    weights: np.ndarray  # (act_dim, obs_dim)
    obs_mean: np.ndarray
    obs_std: np.ndarray

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return np.clip(self.weights @ ((obs - self.obs_mean) / self.obs_std), -1.0, 1.0)


class RunningStat:
    """Welford running mean / variance of observations (ARS's state normalisation)."""

    def __init__(self, dim: int) -> None:
        self.n = 0
        self.mean = np.zeros(dim)
        self.m2 = np.zeros(dim)

    def push_batch(self, x: np.ndarray) -> None:
        x = np.asarray(x, dtype=np.float64).reshape(-1, self.mean.shape[0])
        if x.shape[0] == 0:
            return
        n_b, mean_b = x.shape[0], x.mean(0)
        m2_b = ((x - mean_b) ** 2).sum(0)
        delta = mean_b - self.mean
        total = self.n + n_b
        self.mean = self.mean + delta * n_b / total
        self.m2 = self.m2 + m2_b + delta**2 * self.n * n_b / total
        self.n = total

    @property
    def std(self) -> np.ndarray:
        if self.n < 2:
            return np.ones_like(self.mean)
        # A floor keeps constant observation dimensions from dividing by zero.
        return np.maximum(np.sqrt(self.m2 / (self.n - 1)), 1e-2)


@dataclass
class Rollout:
    """One episode: arrays in the store's canonical layout plus its return."""

    obs: np.ndarray
    action: np.ndarray
    reward: np.ndarray
    terminal: np.ndarray
    truncated: np.ndarray
    next_obs: np.ndarray

    @property
    def ret(self) -> float:
        return float(self.reward.sum())

    def as_episode(self) -> dict[str, np.ndarray]:
        return {"obs": self.obs.astype(np.float32), "action": self.action.astype(np.float32),
                "reward": self.reward.astype(np.float32), "terminal": self.terminal, "truncated": self.truncated,
                "next_obs": self.next_obs.astype(np.float32)}


def rollout(env: object, policy: Callable[[np.ndarray], np.ndarray], seed: int | None, horizon: int = 1000,
            action_noise: float = 0.0, rng: np.random.Generator | None = None) -> Rollout:
    """Run one episode of ``policy`` on an *unwrapped* MuJoCo env (our own time limit ``horizon``).

    Gaussian ``action_noise`` (std, before clipping to [-1, 1]) is added when > 0.
    """
    obs, _ = env.reset(seed=seed)  # type: ignore[attr-defined]
    os_, as_, rs, ts = [], [], [], []
    terminated = False
    for _ in range(horizon):
        a = policy(obs)
        if action_noise > 0:
            assert rng is not None, "action noise needs an rng"
            a = np.clip(a + rng.normal(0.0, action_noise, size=a.shape), -1.0, 1.0)
        os_.append(obs)
        as_.append(a)
        obs, r, terminated, _, _ = env.step(a)  # type: ignore[attr-defined]
        rs.append(r)
        ts.append(terminated)
        if terminated:
            break
    n = len(rs)
    trunc = np.zeros(n, dtype=bool)
    trunc[-1] = not terminated
    next_obs = np.concatenate([np.asarray(os_[1:]).reshape(-1, len(obs)), np.asarray(obs)[None]])
    return Rollout(np.asarray(os_), np.asarray(as_), np.asarray(rs, dtype=np.float64), np.asarray(ts, dtype=bool),
                   trunc, next_obs)


@dataclass
class Snapshot:
    """The policy after an ARS iteration, with its evaluation."""

    iteration: int
    policy: LinearPolicy
    eval_return: float
    env_steps: int
    cpu_time_s: float  # process CPU time since the search started (independent of machine load)
    search_seed: int = 0  # the seed of the ARS run that made it (re-running it reproduces the snapshot)


@dataclass
class ARSConfig:
    """ARS hyper-parameters (defaults: the paper's Hopper settings: N=8, b=4, alpha=0.01, nu=0.025)."""

    n_directions: int = 8
    top: int = 4
    step_size: float = 0.01
    noise: float = 0.025
    reward_shift: float = 1.0
    horizon: int = 1000
    eval_episodes: int = 1


@dataclass
class ARSResult:
    snapshots: list[Snapshot] = field(default_factory=list)
    replay: list[tuple[int, Rollout]] = field(default_factory=list)  # (iteration, rollout) if recorded


def train_ars(env: object, iterations: int, *, seed: int = 0, config: ARSConfig | None = None,
              record_rollouts: bool = False, target_return: float | None = None,
              cpu_budget_s: float | None = None, stall_iterations: int | None = None,
              stall_return: float = float("inf"),
              progress: Callable[[Snapshot], None] | None = None) -> ARSResult:
    """Run ARS on an unwrapped MuJoCo env for up to ``iterations`` iterations.

    Stops early once a snapshot's evaluation reaches ``target_return``, after ``cpu_budget_s``
    seconds of process CPU time (not wall time, so a loaded machine gets the same search), or when no evaluation has reached ``stall_return`` after ``stall_iterations``
    iterations (a search stuck in a local optimum, worth restarting with another seed). Deterministic for a given ``seed`` (MuJoCo is deterministic), so a second run with
    ``record_rollouts=True`` reproduces the same snapshots while keeping every search rollout.
    """
    cfg = config or ARSConfig()
    if not 0 < cfg.top <= cfg.n_directions:
        raise ValueError(f"top must be in 1..n_directions={cfg.n_directions}, got {cfg.top}")
    obs_dim = env.observation_space.shape[0]  # type: ignore[attr-defined]
    act_dim = env.action_space.shape[0]  # type: ignore[attr-defined]
    rng = np.random.default_rng(seed)
    weights = np.zeros((act_dim, obs_dim))
    stats = RunningStat(obs_dim)
    result = ARSResult()
    env_steps, t0 = 0, time.process_time()
    episode_seed = seed * 1_000_003
    for it in range(iterations):
        mean, std = stats.mean.copy(), stats.std.copy()
        deltas = rng.standard_normal((cfg.n_directions, act_dim, obs_dim))
        rewards = np.zeros((cfg.n_directions, 2))
        for k in range(cfg.n_directions):
            for j, sign in enumerate((1.0, -1.0)):
                pol = LinearPolicy(weights + sign * cfg.noise * deltas[k], mean, std)
                episode_seed += 1
                ro = rollout(env, pol, episode_seed, cfg.horizon)
                env_steps += len(ro.reward)
                stats.push_batch(ro.obs)
                rewards[k, j] = ro.ret - cfg.reward_shift * len(ro.reward)
                if record_rollouts:
                    result.replay.append((it, ro))
        order = np.argsort(-rewards.max(axis=1))[: cfg.top]
        used = rewards[order]
        sigma = used.std() if used.std() > 1e-8 else 1.0
        grad = np.tensordot(used[:, 0] - used[:, 1], deltas[order], axes=1)
        weights = weights + cfg.step_size / (cfg.top * sigma) * grad
        # Evaluate the updated policy with the statistics it will be frozen with.
        policy = LinearPolicy(weights.copy(), stats.mean.copy(), stats.std.copy())
        evals = [rollout(env, policy, 10_000_000 + it * 100 + e, cfg.horizon).ret for e in range(cfg.eval_episodes)]
        snap = Snapshot(it, policy, float(np.mean(evals)), env_steps, time.process_time() - t0, seed)
        result.snapshots.append(snap)
        if progress is not None:
            progress(snap)
        if target_return is not None and snap.eval_return >= target_return:
            break
        if cpu_budget_s is not None and snap.cpu_time_s >= cpu_budget_s:
            break
        if (stall_iterations is not None and it + 1 >= stall_iterations
                and max(s.eval_return for s in result.snapshots) < stall_return):
            break
    return result


def save_snapshots(path: str, snapshots: list[Snapshot]) -> None:
    """Write snapshots to an ``.npz`` (numbers only, no pickles); written to a temp name, then renamed."""
    import os

    arrays = {
        "iteration": np.array([s.iteration for s in snapshots]),
        "eval_return": np.array([s.eval_return for s in snapshots]),
        "env_steps": np.array([s.env_steps for s in snapshots]),
        "cpu_time_s": np.array([s.cpu_time_s for s in snapshots]),
        "weights": np.stack([s.policy.weights for s in snapshots]),
        "obs_mean": np.stack([s.policy.obs_mean for s in snapshots]),
        "obs_std": np.stack([s.policy.obs_std for s in snapshots]),
        "search_seed": np.array([s.search_seed for s in snapshots]),
    }
    tmp = f"{path}.tmp-{os.getpid()}.npz"
    np.savez_compressed(tmp, **arrays)
    os.replace(tmp, path)


def load_snapshots(path: str) -> list[Snapshot]:
    """Read snapshots written by :func:`save_snapshots`."""
    with np.load(path, allow_pickle=False) as z:
        return [Snapshot(int(z["iteration"][i]), LinearPolicy(z["weights"][i], z["obs_mean"][i], z["obs_std"][i]),
                         float(z["eval_return"][i]), int(z["env_steps"][i]), float(z["cpu_time_s"][i]),
                         int(z["search_seed"][i]))
                for i in range(len(z["iteration"]))]
