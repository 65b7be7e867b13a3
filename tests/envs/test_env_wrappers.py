"""Observation-history, action-chunk, unnormalisation and episode-statistics wrappers on a counting env."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from toy_tasks import CountingEnv

from dmzoo.envs.wrappers import ActionChunk, EpisodeStatistics, ObservationHistory, UnnormalizeAction


def make() -> gym.Env:
    return gym.wrappers.TimeLimit(CountingEnv(), max_episode_steps=100)


def test_history_is_padded_by_repetition_then_rolls():
    env = ObservationHistory(make(), n_obs_steps=3)
    obs, _ = env.reset(seed=5)  # episode of 2 + 5 % 7 = 7 steps, c = 0.005
    assert obs.shape == (3, 2)
    np.testing.assert_array_equal(obs[:, 0], [0, 0, 0])
    obs, *_ = env.step(np.array([1.0]))
    np.testing.assert_array_equal(obs[:, 0], [0, 0, 1])
    for _ in range(3):
        obs, *_ = env.step(np.array([1.0]))
    np.testing.assert_array_equal(obs[:, 0], [2, 3, 4])
    obs, _ = env.reset(seed=5)  # a new episode starts padded again
    np.testing.assert_array_equal(obs[:, 0], [0, 0, 0])


def test_chunk_applies_actions_in_order_and_history_sees_every_step():
    env = ActionChunk(ObservationHistory(make(), n_obs_steps=2), n_action_steps=3)
    assert env.action_space.shape == (3, 1)
    obs, _ = env.reset(seed=5)
    obs, reward, terminated, truncated, info = env.step(np.array([[1.0], [2.0], [3.0]]))
    assert env.unwrapped.applied == [1.0, 2.0, 3.0]
    assert reward == 6.0 and info["chunk_steps"] == 3 and not terminated
    np.testing.assert_array_equal(obs[:, 0], [2, 3])  # the last two env steps, not the last two chunks
    env.step(np.array([[4.0], [5.0], [6.0]]))
    assert env.unwrapped.applied == [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]


def test_chunk_stops_at_episode_end():
    env = ActionChunk(make(), n_action_steps=4)
    env.reset(seed=1)  # a 3-step episode
    _, reward, terminated, truncated, info = env.step(np.array([[1.0], [2.0], [3.0], [4.0]]))
    assert terminated and not truncated
    assert info["chunk_steps"] == 3 and reward == 6.0
    assert env.unwrapped.applied == [1.0, 2.0, 3.0]


def test_chunk_reports_truncation():
    env = ActionChunk(gym.wrappers.TimeLimit(CountingEnv(), max_episode_steps=2), n_action_steps=3)
    env.reset(seed=6)  # 8-step episode cut at 2
    _, _, terminated, truncated, info = env.step(np.ones((3, 1)))
    assert truncated and not terminated and info["chunk_steps"] == 2


def test_chunk_rejects_wrong_shape():
    env = ActionChunk(make(), n_action_steps=2)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.ones((3, 1)))


def test_unnormalize_maps_model_units_to_env_units():
    env = UnnormalizeAction(make(), lambda a: a * 10.0 + 5.0)
    env.reset(seed=0)
    env.step(np.array([0.5]))
    assert env.unwrapped.applied == [10.0]
    assert env.action_space.low.tolist() == [-1.0]


def test_episode_statistics_record():
    env = EpisodeStatistics(make(), lambda info: {"success": float(info["success"]), "c": info["c"]})
    env.reset(seed=3)  # 5 steps, c = 0.003
    for t in range(5):
        _, _, terminated, truncated, info = env.step(np.array([2.0]))
    assert terminated
    ep = info["episode"]
    assert ep["return"] == 10.0 and ep["length"] == 5 and ep["seed"] == 3
    assert ep["terminated"] and not ep["truncated"] and not ep["success"]
    assert ep["metrics"]["c"] == pytest.approx(0.003)


def test_numpy_fn_wraps_a_torch_normaliser():
    import torch

    from dmzoo.envs.wrappers import numpy_fn

    fn = numpy_fn(lambda t: t * torch.tensor([2.0]) + 1.0)
    out = fn(np.array([[0.5], [-1.0]]))
    assert isinstance(out, np.ndarray)
    np.testing.assert_allclose(out, [[2.0], [-1.0]])


def test_evaluate_unnormalises_the_agents_actions():
    from toy_tasks import TOY_TASK, register_toy

    from dmzoo.envs.evaluate import evaluate

    register_toy()

    class Half:
        def act(self, obs):
            return np.full((obs.shape[0], 1), 0.5)

    result = evaluate(Half(), TOY_TASK, episodes=2, seed=0, action_unnormalize=lambda a: a * 4.0)
    for r in result.records:
        assert r.episode_return == pytest.approx(2.0 * r.length)  # each step applied 0.5 * 4
