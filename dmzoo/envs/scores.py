"""Score functions: D4RL-normalised returns and the per-episode record every score is computed from.

The reference returns are D4RL's published table (``REF_MIN_SCORE`` / ``REF_MAX_SCORE`` in
``d4rl/infos.py`` of https://github.com/Farama-Foundation/D4RL): the min is a random policy's
return and the max an expert's, and the normalised score is ``100 * (R - min) / (max - min)``.
The locomotion entries are the same for every dataset of an environment (random, medium, expert,
...), so they are stored per environment.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

# (random / min, expert / max) returns, copied from d4rl/infos.py (REF_MIN_SCORE, REF_MAX_SCORE).
D4RL_REFERENCE_SCORES: dict[str, tuple[float, float]] = {
    "hopper": (-20.272305, 3234.3),
    "halfcheetah": (-280.178953, 12135.0),
    "walker2d": (1.629008, 4592.3),
    "ant": (-325.6, 3879.7),
    "maze2d-open": (0.01, 20.66),
    "maze2d-umaze": (23.85, 161.86),
    "maze2d-medium": (13.13, 277.39),
    "maze2d-large": (6.7, 273.99),
    "maze2d-umaze-dense": (68.537689, 193.66285642381482),
    "maze2d-medium-dense": (44.264742, 297.4552547777125),
    "maze2d-large-dense": (30.569041, 303.4857382709002),
    # antmaze: sparse reward 1 on reaching the goal, so the normalised score is 100 * success.
    "antmaze-umaze": (0.0, 1.0),
    "antmaze-medium": (0.0, 1.0),
    "antmaze-large": (0.0, 1.0),
    # kitchen: one reward per completed sub-task out of four.
    "kitchen": (0.0, 4.0),
}


def d4rl_normalized_score(env: str, episode_return: float) -> float:
    """D4RL-normalised score of ``episode_return`` on ``env`` (0 = random policy, 100 = expert)."""
    try:
        low, high = D4RL_REFERENCE_SCORES[env]
    except KeyError:
        raise ValueError(
            f"no D4RL reference scores for {env!r}; expected one of {sorted(D4RL_REFERENCE_SCORES)}"
        ) from None
    return 100.0 * (float(episode_return) - low) / (high - low)


@dataclass
class EpisodeRecord:
    """What one finished episode produced; every score is a function of this record.

    ``metrics`` holds the maximum over the episode's steps of each per-step metric the task
    extracts from the env's ``info`` (PushT coverage, kitchen sub-tasks completed, success as 0/1).
    """

    episode: int
    seed: int
    episode_return: float
    length: int
    terminated: bool
    truncated: bool
    success: bool
    score: float = float("nan")
    metrics: dict[str, float] = field(default_factory=dict)


ScoreFn = Callable[[EpisodeRecord], float]


def return_score(record: EpisodeRecord) -> float:
    """The undiscounted episode return as the score."""
    return float(record.episode_return)


def success_score(record: EpisodeRecord) -> float:
    """1.0 for a successful episode and 0.0 otherwise (the mean is the success rate)."""
    return 1.0 if record.success else 0.0


def d4rl_return_score(env: str) -> ScoreFn:
    """A score function giving the D4RL-normalised return on ``env``."""
    d4rl_normalized_score(env, 0.0)  # fail at registration, not at the first evaluation

    def score(record: EpisodeRecord) -> float:
        return d4rl_normalized_score(env, record.episode_return)

    score.__doc__ = f"D4RL-normalised return on {env} (0 random, 100 expert)"
    return score


def d4rl_metric_score(env: str, metric: str) -> ScoreFn:
    """A score function normalising the episode maximum of ``metric`` with ``env``'s D4RL references."""
    d4rl_normalized_score(env, 0.0)

    def score(record: EpisodeRecord) -> float:
        return d4rl_normalized_score(env, record.metrics.get(metric, 0.0))

    score.__doc__ = f"D4RL-normalised {metric} on {env}"
    return score


def max_metric_score(metric: str) -> ScoreFn:
    """A score function giving the episode maximum of a per-step metric (e.g. PushT's reward)."""

    def score(record: EpisodeRecord) -> float:
        if metric not in record.metrics:
            raise ValueError(f"episode record has no metric {metric!r}; it has {sorted(record.metrics)}")
        return float(record.metrics[metric])

    score.__doc__ = f"maximum of {metric} over the episode"
    return score
