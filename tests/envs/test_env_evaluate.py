"""Vectorised evaluation: seeding, exact episode counts, K-invariance and the summary's statistics."""

from __future__ import annotations

import math

import numpy as np
import pytest
from toy_tasks import TOY_TASK, ScriptedAgent, expected_return, register_toy

from dmzoo.envs.evaluate import episode_seed, evaluate


@pytest.fixture(autouse=True)
def toy_task():
    register_toy()


def test_episode_count_and_seeds_are_exact():
    result = evaluate(ScriptedAgent(), TOY_TASK, episodes=7, num_envs=3, seed=5)
    assert [r.episode for r in result.records] == list(range(7))
    assert [r.seed for r in result.records] == [episode_seed(5, i) for i in range(7)]
    assert result.summary["episodes"] == 7
    for r in result.records:
        assert r.episode_return == pytest.approx(expected_return(r.seed))
        assert r.length == 2 + r.seed % 7
        assert r.terminated and not r.truncated
        assert r.success == ((r.seed % 1000) / 1000.0 > 0.5)


def test_k1_and_k4_give_identical_records():
    one = evaluate(ScriptedAgent(), TOY_TASK, episodes=9, num_envs=1, seed=3)
    four = evaluate(ScriptedAgent(), TOY_TASK, episodes=9, num_envs=4, seed=3)
    assert one.records == four.records
    for key in ("score", "score_std", "score_ci_low", "score_ci_high", "success_rate", "length_mean"):
        assert one.summary[key] == four.summary[key]


def test_async_matches_sync():
    sync = evaluate(ScriptedAgent(), TOY_TASK, episodes=4, num_envs=2, seed=1)
    asyn = evaluate(ScriptedAgent(), TOY_TASK, episodes=4, num_envs=2, seed=1, vectorization="async")
    assert sync.records == asyn.records


def test_more_envs_than_episodes():
    result = evaluate(ScriptedAgent(), TOY_TASK, episodes=2, num_envs=8, seed=0)
    assert [r.episode for r in result.records] == [0, 1]


def test_summary_statistics_match_closed_form():
    result = evaluate(ScriptedAgent(), TOY_TASK, episodes=5, num_envs=2, seed=11)
    scores = np.array([expected_return(episode_seed(11, i)) for i in range(5)])
    s = result.summary
    assert s["score"] == pytest.approx(scores.mean())
    assert s["score_stderr"] == pytest.approx(scores.std(ddof=1) / math.sqrt(5))
    # two-sided 95% Student-t critical value for 4 degrees of freedom (statistical tables)
    assert s["score_ci_high"] - s["score"] == pytest.approx(2.776445 * s["score_stderr"], rel=1e-5)
    assert s["latency_ms"] >= 0.0 and s["act_calls"] > 0


def test_episode_truncation_is_not_termination():
    # the toy episodes last 2..8 steps; a 3-step limit truncates the longer ones
    result = evaluate(ScriptedAgent(), TOY_TASK, episodes=6, num_envs=2, seed=2, max_episode_steps=3)
    for r in result.records:
        natural = 2 + r.seed % 7
        assert r.length == min(natural, 3)
        assert r.terminated == (natural <= 3)
        assert r.truncated == (natural >= 3)


def test_agent_reset_masks_cover_every_episode_start():
    agent = ScriptedAgent()
    evaluate(agent, TOY_TASK, episodes=6, num_envs=2, seed=0)
    starts = sum(int(m.sum()) for m in agent.resets)
    # 6 real episodes start, plus at most one padding episode per env
    assert 6 <= starts <= 8
    assert agent.resets[0].tolist() == [True, True]


def test_bad_arguments_are_rejected():
    with pytest.raises(ValueError, match="episodes"):
        evaluate(ScriptedAgent(), TOY_TASK, episodes=0)
    with pytest.raises(ValueError, match="vectorization"):
        evaluate(ScriptedAgent(), TOY_TASK, episodes=1, vectorization="threads")
    with pytest.raises(ValueError, match="unknown task"):
        evaluate(ScriptedAgent(), "no-such-task", episodes=1)

    class WrongShape:
        def act(self, obs):
            return np.zeros((obs.shape[0], 3))

    with pytest.raises(ValueError, match="shape"):
        evaluate(WrongShape(), TOY_TASK, episodes=1)


def test_video_is_written(tmp_path):
    evaluate(ScriptedAgent(), TOY_TASK, episodes=2, num_envs=1, seed=0, video_dir=tmp_path, video_episodes=1)
    files = sorted(tmp_path.glob("*.gif"))
    assert [f.name for f in files] == [f"{TOY_TASK}_seed{episode_seed(0, 0)}.gif"]
    import imageio.v2 as imageio

    frames = imageio.mimread(files[0])
    assert len(frames) == 2 + episode_seed(0, 0) % 7 + 1  # reset frame + one per step
