"""Samplers: exact window padding, no crossing of episodes, returns equal a direct loop."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from dmzoo.data.sequence import SequenceDataset
from dmzoo.data.trajectory import TrajectoryDataset, discounted_returns
from dmzoo.data.transition import TransitionDataset
from dmzoo.data.windows import EpisodeData, batched_collate, window_starts

from data_helpers import make_episode

LENGTHS = (5, 1, 9, 3)


def _data(lengths=LENGTHS, terminal_every=2, next_obs=False) -> EpisodeData:
    eps = [make_episode(n, offset=100.0 * i, terminal=i % terminal_every == 0) for i, n in enumerate(lengths)]
    arrays = {k: np.concatenate([e[k] for e in eps]) for k in eps[0]}
    if next_obs:
        arrays["next_obs"] = arrays["obs"] + 0.5
    return EpisodeData(arrays, np.cumsum(lengths))


def _expected_window(ep_len: int, ep_offset: float, u: int, length: int) -> np.ndarray:
    """Loop definition of an edge-padded window: row t -> clamp(t, 0, len-1)."""
    return np.array([ep_offset + min(max(u + j, 0), ep_len - 1) for j in range(length)], dtype=np.float32)


def test_window_starts_counts_follow_padding_formula():
    eps, offs = window_starts(np.array([5, 1, 9]), window=4, pad_before=1, pad_after=2)
    # per episode: max(0, L - W + pad_before + pad_after + 1)
    assert np.bincount(eps, minlength=3).tolist() == [5, 1, 9]
    assert offs[eps == 0].tolist() == [-1, 0, 1, 2, 3]
    assert offs[eps == 1].tolist() == [-1]


@pytest.mark.parametrize("horizon, to, ta", [(16, 2, 8), (4, 2, 2), (3, 1, 1), (6, 3, 4)])
def test_sequence_windows_pad_exactly_and_never_cross(horizon, to, ta):
    data = _data()
    ds = SequenceDataset(data, horizon=horizon, obs_horizon=to, action_horizon=ta)
    expected = []
    for i, n in enumerate(LENGTHS):
        for u in range(-(to - 1), n - horizon + (ta - 1) + 1):
            expected.append((i, u))
    assert len(ds) == len(expected)
    batch = ds.__getitems__(np.arange(len(ds)))
    assert batch["obs"].shape == (len(ds), to, 3) and batch["action"].shape == (len(ds), horizon, 2)
    for row, (i, u) in enumerate(expected):
        want = _expected_window(LENGTHS[i], 100.0 * i, u, horizon)
        np.testing.assert_array_equal(batch["action"][row, :, 0], -want)
        np.testing.assert_array_equal(batch["obs"][row, :, 0], want[:to])
        # every value comes from episode i: offsets 100*i .. 100*i + len - 1
        assert np.all((batch["action"][row] <= -100.0 * i) & (batch["action"][row] > -100.0 * i - 100))
    single = ds[len(ds) - 1]
    np.testing.assert_array_equal(single["action"], batch["action"][-1])


def test_sequence_every_step_is_a_window_start_for_standard_padding():
    # pad_before = To - 1 means each step t is the last observed step of exactly one window.
    ds = SequenceDataset(_data(lengths=(20,)), horizon=16, obs_horizon=2, action_horizon=8)
    last_obs = ds.__getitems__(np.arange(len(ds)))["obs"][:, -1, 0]
    assert sorted(last_obs.tolist())[:13] == list(range(13))
    assert len(ds) == 20 - 16 + 1 + 1 + 7


def test_sequence_key_map_and_episode_subset():
    data = _data()
    data.arrays["state"] = data.arrays.pop("obs")
    ds = SequenceDataset(data, horizon=2, obs_horizon=1, action_horizon=1, key_map={"obs": "state"}, episodes=[2])
    batch = ds.__getitems__(np.arange(len(ds)))
    assert len(ds) == 9 - 2 + 1 and np.all(batch["obs"] >= 200)
    with pytest.raises(KeyError, match="state"):
        SequenceDataset(data, horizon=2, obs_horizon=1, action_horizon=1)
    with pytest.raises(ValueError, match="obs_horizon"):
        SequenceDataset(data, horizon=2, obs_horizon=3, key_map={"obs": "state"})


def _loop_returns(rewards, terminals, discount, penalty):
    out = np.zeros(len(rewards))
    g = 0.0
    for t in reversed(range(len(rewards))):
        r = rewards[t] + (penalty if terminals[t] else 0.0)
        g = r + discount * g
        out[t] = g
    return out


def test_discounted_returns_match_loop():
    rng = np.random.default_rng(0)
    r = rng.normal(size=50)
    ends = np.array([10, 11, 37, 50])
    got = discounted_returns(r, ends, 0.97)
    start = 0
    for e in ends:
        np.testing.assert_allclose(got[start:e], _loop_returns(r[start:e], np.zeros(e - start), 0.97, 0.0), rtol=1e-12)
        start = e


@pytest.mark.parametrize("padding", ["zero", "edge", "none"])
def test_trajectory_segments_values_and_padding(padding):
    data = _data()
    h, gamma, pen = 4, 0.9, -100.0
    ds = TrajectoryDataset(data, horizon=h, discount=gamma, terminal_penalty=pen, padding=padding)
    batch = ds.__getitems__(np.arange(len(ds)))
    row = 0
    for i, n in enumerate(LENGTHS):
        ep = make_episode(n, offset=100.0 * i, terminal=i % 2 == 0)
        returns = _loop_returns(ep["reward"].astype(np.float64), ep["terminal"], gamma, pen)
        starts = range(n) if padding != "none" else range(max(0, n - h + 1))
        for s in starts:
            assert batch["value"][row] == pytest.approx(returns[s], rel=1e-5)
            assert batch["episode_return"][row] == pytest.approx(float(ep["reward"].sum()), rel=1e-5)
            for j in range(h):
                real = s + j < n
                assert batch["mask"][row, j] == real
                want_obs = ep["obs"][min(s + j, n - 1), 0] if (real or padding == "edge") else 0.0
                assert batch["obs"][row, j, 0] == want_obs
                assert batch["rtg"][row, j] == pytest.approx(returns[s + j] if real else 0.0, rel=1e-5)
            row += 1
    assert row == len(ds)


def test_transitions_next_obs_and_truncation():
    data = _data(lengths=(3, 4), terminal_every=2)  # episode 0 terminal, episode 1 truncated
    ds = TransitionDataset(data)
    # the truncated last step (row 6) has no s' and is dropped; the terminal one (row 2) stays
    assert len(ds) == 6
    b = ds.__getitems__(np.arange(6))
    np.testing.assert_array_equal(b["obs"][:, 0], [0, 1, 2, 100, 101, 102])
    np.testing.assert_array_equal(b["next_obs"][:, 0], [1, 2, 2, 101, 102, 103])
    np.testing.assert_array_equal(b["terminal"][:, 0], [0, 0, 1, 0, 0, 0])
    assert b["reward"].shape == (6, 1)
    with_next = TransitionDataset(_data(lengths=(3, 4), next_obs=True))
    assert len(with_next) == 7
    np.testing.assert_array_equal(with_next.__getitems__([6])["next_obs"][:, 0], [103.5])


def test_transition_reward_normalisation():
    data = _data(lengths=(3, 4))
    raw = data.arrays["reward"].astype(np.float64)
    returns = np.array([raw[:3].sum(), raw[3:].sum()])
    ds = TransitionDataset(data, reward_normalization="returns_range", max_episode_steps=1000)
    np.testing.assert_allclose(ds.reward, raw * 1000 / (returns.max() - returns.min()), rtol=1e-6)
    std = TransitionDataset(data, reward_normalization="standard")
    np.testing.assert_allclose(std.reward, (raw - raw.mean()) / raw.std(), rtol=1e-5, atol=1e-6)
    shifted = TransitionDataset(data, reward_scale=2.0, reward_shift=-1.0)
    np.testing.assert_allclose(shifted.reward, 2 * raw - 1, rtol=1e-6)
    with pytest.raises(ValueError, match="reward_normalization"):
        TransitionDataset(data, reward_normalization="iql")


def test_dataloader_uses_batched_fetch():
    ds = SequenceDataset(_data(), horizon=4, obs_horizon=2, action_horizon=2)
    calls = []
    original = ds.__getitems__

    def spy(idx):
        calls.append(len(idx))
        return original(idx)

    ds.__getitems__ = spy  # instance attribute: the fetcher looks it up on the dataset object
    loader = torch.utils.data.DataLoader(ds, batch_size=5, collate_fn=batched_collate)
    first = next(iter(loader))
    assert isinstance(first["obs"], torch.Tensor) and first["obs"].shape == (5, 2, 3)
    assert calls == [5]
