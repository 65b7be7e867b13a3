"""D4RL-style MuJoCo locomotion datasets ("medium", "expert", "medium-replay") from ARS policies.

The behaviour policies are snapshots of one augmented-random-search run (:mod:`.ars`), cached in
``<out folder>/<env>_ars_seed<seed>.npz`` so the three datasets of an environment share it:

``expert``         the best snapshot, rolled out with Gaussian action noise;
``medium``         the snapshot whose noisy return is closest to ``medium_target`` (D4RL-normalised
                   score, default 45: D4RL's hopper-medium scores about 44), rolled out the same way;
``medium_replay``  every rollout the search itself made up to the medium snapshot's iteration (the
                   search is re-run with the same seed and checked to reproduce the cached snapshot).

Scores are D4RL-normalised, ``100 * (R - R_random) / (R_expert - R_random)``, with the reference
returns of D4RL's ``d4rl/infos.py`` (``REF_MIN_SCORE`` / ``REF_MAX_SCORE``).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from dmzoo.data.generate.ars import (ARSConfig, ARSResult, Snapshot, load_snapshots, rollout, save_snapshots,
                                     train_ars)
from dmzoo.data.generate.common import Episode, write_dataset
from dmzoo.data.store import EpisodeStore

ENV_IDS = {"hopper": "Hopper-v5", "halfcheetah": "HalfCheetah-v5", "walker2d": "Walker2d-v5"}
# D4RL reference returns (d4rl/infos.py, REF_MIN_SCORE / REF_MAX_SCORE for the -v2 datasets).
D4RL_REF_RETURNS = {
    "hopper": (-20.272305, 3234.3),
    "halfcheetah": (-280.178953, 12135.0),
    "walker2d": (1.629008, 4592.3),
}
# ARS settings per environment: the paper's V2-t hyper-parameters (Mania et al. 2018); the shift
# is the alive bonus removed from the search's reward (HalfCheetah has none).
ARS_CONFIGS = {
    "hopper": ARSConfig(n_directions=8, top=4, step_size=0.01, noise=0.025, reward_shift=1.0),
    "halfcheetah": ARSConfig(n_directions=32, top=4, step_size=0.02, noise=0.03, reward_shift=0.0),
    "walker2d": ARSConfig(n_directions=40, top=30, step_size=0.03, noise=0.025, reward_shift=1.0),
}
# Restart a search stalled below this fraction of D4RL's expert return after 80 iterations; only
# for Hopper, where a stall is a known failure (standing, then falling); elsewhere progress is slow
# but steady, and a restart would throw it away.
STALL_FRACTION = {"hopper": 0.3, "halfcheetah": 0.0, "walker2d": 0.0}
KINDS = ("medium", "expert", "medium_replay")


def d4rl_normalized_score(env: str, returns: np.ndarray | float) -> np.ndarray:
    """D4RL-normalised score (0 = random policy, 100 = D4RL's expert) of raw episode returns."""
    if env not in D4RL_REF_RETURNS:
        raise ValueError(f"no D4RL reference returns for {env!r}; expected one of {sorted(D4RL_REF_RETURNS)}")
    lo, hi = D4RL_REF_RETURNS[env]
    return 100.0 * (np.asarray(returns, dtype=np.float64) - lo) / (hi - lo)


def make_locomotion_env(env: str) -> object:
    """The unwrapped gymnasium MuJoCo env (time limits are applied by the rollouts themselves)."""
    if env not in ENV_IDS:
        raise ValueError(f"env must be one of {sorted(ENV_IDS)}, got {env!r}")
    import gymnasium as gym

    return gym.make(ENV_IDS[env]).unwrapped


def train_or_load_policies(env: str, cache: Path, *, seed: int, iterations: int, cpu_budget_s: float,
                           target_return: float | None, config: ARSConfig, restarts: int = 4,
                           stall_iterations: int = 80, stall_fraction: float = 0.3,
                           progress: bool = True) -> list[Snapshot]:
    """ARS snapshots for ``env``: read from ``cache`` if it exists, else searched and written there.

    A linear-policy search sometimes settles in a local optimum (Hopper standing, then falling,
    for hundreds of iterations); a run whose evaluation has not reached ``stall_fraction`` of
    ``target_return`` after ``stall_iterations`` iterations is restarted with the next seed
    (``1000 * seed + k``), up to ``restarts`` times within ``cpu_budget_s`` of CPU time. The run with the best
    snapshot is kept.
    """
    if cache.exists():
        return load_snapshots(str(cache))
    sim = make_locomotion_env(env)

    def report(s: Snapshot) -> None:
        if progress and s.iteration % 10 == 0:
            print(f"ars[{env}] seed {s.search_seed} iteration {s.iteration}: eval return {s.eval_return:.0f}, "
                  f"{s.env_steps} steps, {s.cpu_time_s:.0f} s CPU", flush=True)

    best: list[Snapshot] = []
    t0 = time.process_time()
    stall_return = stall_fraction * target_return if target_return is not None else float("-inf")
    for k in range(restarts + 1):
        left = cpu_budget_s - (time.process_time() - t0)
        if left <= 0:
            break
        result = train_ars(sim, iterations, seed=1000 * seed + k, config=config, target_return=target_return,
                           cpu_budget_s=left, stall_iterations=stall_iterations if k < restarts else None,
                           stall_return=stall_return, progress=report)
        if not best or max(s.eval_return for s in result.snapshots) > max(s.eval_return for s in best):
            best = result.snapshots
        if max(s.eval_return for s in result.snapshots) >= stall_return:
            break
    cache.parent.mkdir(parents=True, exist_ok=True)
    save_snapshots(str(cache), best)
    return best


def select_snapshot(env: str, snapshots: list[Snapshot], kind: str, *, medium_target: float, action_noise: float,
                    seed: int, horizon: int = 1000, candidates: int = 5,
                    episodes: int = 3) -> tuple[Snapshot, float]:
    """Pick the behaviour policy: re-evaluate a few candidates with the dataset's action noise.

    A single noiseless evaluation per iteration is a noisy estimate, so the ``candidates``
    snapshots nearest the target are re-scored over ``episodes`` noisy episodes. Returns the
    chosen snapshot and its re-evaluated mean normalised score.
    """
    if not snapshots:
        raise ValueError("no ARS snapshots to choose from")
    scores = d4rl_normalized_score(env, np.array([s.eval_return for s in snapshots]))
    if kind == "expert":
        order = np.argsort(-scores)[:candidates]
    else:
        order = np.argsort(np.abs(scores - medium_target))[:candidates]
    sim = make_locomotion_env(env)
    best: tuple[Snapshot, float] | None = None
    for rank, idx in enumerate(order):
        rng = np.random.default_rng([seed, 77, rank])
        rets = [rollout(sim, snapshots[idx].policy, 20_000_000 + 100 * rank + e, horizon, action_noise=action_noise,
                        rng=rng).ret for e in range(episodes)]
        score = float(d4rl_normalized_score(env, np.mean(rets)))
        better = (best is None or (score > best[1] if kind == "expert"
                                   else abs(score - medium_target) < abs(best[1] - medium_target)))
        if better:
            best = (snapshots[idx], score)
    assert best is not None
    return best


def generate_locomotion(out: str | Path, *, env: str = "hopper", kind: str = "medium", steps: int = 100_000,
                        max_episodes: int = 10_000, seed: int = 0, action_noise: float = 0.1,
                        medium_target: float = 45.0, policy_cache: str | Path | None = None,
                        ars_iterations: int = 1000, ars_cpu_budget_s: float = 400.0,
                        ars_config: ARSConfig | None = None, resume: bool = True, overwrite: bool = False,
                        progress: bool = True) -> EpisodeStore:
    """Generate a ``kind`` dataset of about ``steps`` environment steps for ``env`` into ``out``.

    The last episode is completed, so a store may hold slightly more than ``steps`` steps.
    """
    if kind not in KINDS:
        raise ValueError(f"kind must be one of {KINDS}, got {kind!r}")
    if steps <= 0:
        raise ValueError(f"steps must be positive, got {steps}")
    out = Path(out)
    if env not in ENV_IDS:
        raise ValueError(f"env must be one of {sorted(ENV_IDS)}, got {env!r}")
    cfg = ars_config or ARS_CONFIGS[env]
    cache = Path(policy_cache) if policy_cache is not None else out.parent / f"{env}_ars_seed{seed}.npz"
    t0 = time.perf_counter()
    lo, hi = D4RL_REF_RETURNS.get(env, (0.0, 1.0))
    # Expert-level snapshot: stop searching once the policy reaches D4RL's expert return.
    snapshots = train_or_load_policies(env, cache, seed=seed, iterations=ars_iterations,
                                       cpu_budget_s=ars_cpu_budget_s, target_return=hi, config=cfg,
                                       stall_fraction=STALL_FRACTION[env], progress=progress)
    chosen, chosen_score = select_snapshot(env, snapshots, "expert" if kind == "expert" else "medium",
                                           medium_target=medium_target, action_noise=action_noise, seed=seed,
                                           horizon=cfg.horizon)
    policy_time = time.perf_counter() - t0
    sim = make_locomotion_env(env)
    replay: ARSResult | None = None
    if kind == "medium_replay":
        replay = train_ars(sim, chosen.iteration + 1, seed=chosen.search_seed, config=cfg, record_rollouts=True)
        if not np.allclose(replay.snapshots[-1].policy.weights, chosen.policy.weights):
            raise ValueError(f"re-running ARS with seed {chosen.search_seed} did not reproduce snapshot {chosen.iteration} of "
                             f"{cache}; delete the cache (it was made with other settings) and run again")
        n_episodes = len(replay.replay)
    else:
        n_episodes = max_episodes

    def make(i: int) -> Episode:
        if replay is not None:
            return replay.replay[i][1].as_episode()
        rng = np.random.default_rng([seed, i])
        return rollout(sim, chosen.policy, seed * 1_000_000 + i, cfg.horizon, action_noise=action_noise,
                       rng=rng).as_episode()

    def extra(store: EpisodeStore) -> dict[str, float]:
        ends = store.episode_ends
        rets = np.add.reduceat(np.asarray(store.array("reward")[:], dtype=np.float64),
                               np.concatenate([[0], ends[:-1]]))
        norm = d4rl_normalized_score(env, rets)
        return {"normalized_score_mean": float(norm.mean()), "normalized_score_std": float(norm.std())}

    card = {
        "dataset": f"{env}_{kind}",
        "env_id": ENV_IDS[env],
        "policy": (f"linear policy from augmented random search (ARS V2-t), snapshot of iteration "
                   f"{chosen.iteration}" + ("; all search rollouts up to it" if kind == "medium_replay"
                                            else f", Gaussian action noise std {action_noise}")),
        "kind": kind,
        "ars_config": vars(cfg),
        "ars_search_seed": chosen.search_seed,
        "ars_snapshot_iteration": chosen.iteration,
        "ars_snapshot_eval_return": chosen.eval_return,
        "ars_snapshot_env_steps": chosen.env_steps,
        "ars_search_cpu_time_s": float(snapshots[-1].cpu_time_s),  # of the kept run
        "ars_iterations_run": len(snapshots),
        "ars_best_eval_return": float(max(s.eval_return for s in snapshots)),
        "behaviour_policy_normalized_score_estimate": chosen_score,
        "policy_selection_wall_time_s": round(policy_time, 2),
        "action_noise_std": 0.0 if kind == "medium_replay" else action_noise,
        "d4rl_ref_returns": {"random": lo, "expert": hi, "source": "d4rl/infos.py REF_MIN_SCORE/REF_MAX_SCORE"},
        "seed": seed,
        "horizon": cfg.horizon,
    }
    try:
        return write_dataset(out, make, episodes=n_episodes, card=card, card_extra=extra, success_key=None,
                             attrs={"source": "generated", "env_id": ENV_IDS[env], "generator": "locomotion"},
                             resume=resume, overwrite=overwrite, desc=f"{env}[{kind}]", progress=progress,
                             stop_after_steps=steps)
    finally:
        sim.close()  # type: ignore[attr-defined]
