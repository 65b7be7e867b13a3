"""D4RL normalisation against the published reference table, and the t-based summary statistics."""

from __future__ import annotations

import math

import pytest

from dmzoo.envs.scores import D4RL_REFERENCE_SCORES, EpisodeRecord, d4rl_normalized_score, d4rl_return_score
from dmzoo.envs.stats import student_t_cdf, student_t_quantile, summarize_scores

# random / expert returns as printed in d4rl/infos.py (REF_MIN_SCORE / REF_MAX_SCORE)
PUBLISHED = {
    "hopper": (-20.272305, 3234.3),
    "halfcheetah": (-280.178953, 12135.0),
    "walker2d": (1.629008, 4592.3),
    "maze2d-umaze": (23.85, 161.86),
    "maze2d-medium": (13.13, 277.39),
    "maze2d-large": (6.7, 273.99),
    "antmaze-umaze": (0.0, 1.0),
    "kitchen": (0.0, 4.0),
}


@pytest.mark.parametrize("env", sorted(PUBLISHED))
def test_random_maps_to_0_and_expert_to_100(env):
    low, high = PUBLISHED[env]
    assert d4rl_normalized_score(env, low) == pytest.approx(0.0, abs=1e-9)
    assert d4rl_normalized_score(env, high) == pytest.approx(100.0)
    assert d4rl_normalized_score(env, (low + high) / 2) == pytest.approx(50.0)


def test_every_table_entry_is_normalisable():
    for env, (low, high) in D4RL_REFERENCE_SCORES.items():
        assert high > low, env
        assert d4rl_normalized_score(env, high) == pytest.approx(100.0)


def test_unknown_env_is_a_clear_error():
    with pytest.raises(ValueError, match="no D4RL reference"):
        d4rl_normalized_score("hoper", 1.0)
    with pytest.raises(ValueError, match="no D4RL reference"):
        d4rl_return_score("hoper")


def test_score_function_reads_the_return():
    rec = EpisodeRecord(episode=0, seed=0, episode_return=3234.3, length=1000, terminated=False, truncated=True, success=False)
    assert d4rl_return_score("hopper")(rec) == pytest.approx(100.0)


@pytest.mark.parametrize(
    "df, expected",  # two-sided 95% critical values from standard t tables
    [(1, 12.7062), (2, 4.3027), (5, 2.5706), (10, 2.2281), (30, 2.0423), (120, 1.9799)],
)
def test_t_quantile_matches_tables(df, expected):
    assert student_t_quantile(0.975, df) == pytest.approx(expected, abs=1e-4)
    assert student_t_quantile(0.025, df) == pytest.approx(-expected, abs=1e-4)


def test_t_cdf_limits():
    assert student_t_cdf(0.0, 3) == pytest.approx(0.5)
    # df=1 is the Cauchy distribution: F(1) = 1/2 + atan(1)/pi = 0.75
    assert student_t_cdf(1.0, 1) == pytest.approx(0.75)
    # df=2 has F(t) = 1/2 + t / (2 sqrt(2 + t^2))
    assert student_t_cdf(1.5, 2) == pytest.approx(0.5 + 1.5 / (2 * math.sqrt(2 + 1.5**2)))


def test_summary_of_known_sample():
    s = summarize_scores([1.0, 2.0, 3.0])
    assert s["mean"] == 2.0 and s["std"] == pytest.approx(1.0)
    assert s["stderr"] == pytest.approx(1 / math.sqrt(3))
    assert s["ci_halfwidth"] == pytest.approx(4.302653 / math.sqrt(3), rel=1e-6)
    single = summarize_scores([4.0])
    assert single["mean"] == 4.0 and math.isnan(single["stderr"])
    with pytest.raises(ValueError):
        summarize_scores([])
