"""EpisodeMetrics: order-independent summary, refusal to double count, empty input."""

from __future__ import annotations

import math

import pytest

from dmzoo.envs.metrics import EpisodeMetrics
from dmzoo.envs.scores import EpisodeRecord


def rec(i: int, score: float, success: bool = False) -> EpisodeRecord:
    return EpisodeRecord(episode=i, seed=100 + i, episode_return=score, length=10 + i, terminated=success, truncated=not success, success=success, score=score)


def test_summary_does_not_depend_on_update_order():
    a, b = EpisodeMetrics(), EpisodeMetrics()
    a.update([rec(0, 1.0), rec(1, 2.0, True)], latency_ms_sum=6.0, act_calls=3)
    a.update([rec(2, 6.0)])
    b.update([rec(2, 6.0), rec(0, 1.0)])
    b.update([rec(1, 2.0, True)], latency_ms_sum=6.0, act_calls=3)
    sa, sb = a.compute(), b.compute()
    assert sa == sb
    assert sa["score"] == 3.0 and sa["episodes"] == 3.0
    assert sa["score_std"] == pytest.approx(math.sqrt(7.0))  # deviations -2, -1, 3 -> 14 / 2
    assert sa["success_rate"] == pytest.approx(1 / 3) and sa["length_mean"] == 11.0
    assert sa["latency_ms"] == 2.0
    assert sa["terminated_rate"] + sa["truncated_rate"] == pytest.approx(1.0)


def test_double_counted_episode_is_an_error():
    m = EpisodeMetrics()
    m.update([rec(0, 1.0), rec(0, 1.0)])
    with pytest.raises(RuntimeError, match="twice"):
        m.compute()


def test_no_episodes_is_an_error():
    m = EpisodeMetrics()
    m.update([])
    with pytest.raises(ValueError, match="no finished episodes"):
        m.compute()
