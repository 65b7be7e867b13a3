"""Resumable writing and data-card statistics shared by every generator."""

import numpy as np
import pytest

from dmzoo.data.generate.common import write_dataset
from dmzoo.data.store import EpisodeStore, partial_path


def _episode(i: int) -> dict[str, np.ndarray]:
    # Episode i has i + 2 steps with reward 1 each, and succeeds when i is even.
    n = i + 2
    success = np.zeros(n, dtype=bool)
    success[-1] = i % 2 == 0
    return {"obs": np.full((n, 3), i, dtype=np.float32), "action": np.zeros((n, 1), dtype=np.float32),
            "reward": np.ones(n, dtype=np.float32), "terminal": np.zeros(n, dtype=bool),
            "truncated": np.eye(1, n, n - 1, dtype=bool)[0], "info/success": success}


def test_card_statistics_match_data(tmp_path):
    store = write_dataset(tmp_path / "d.zarr", _episode, episodes=4, attrs={"env_id": "toy"},
                          card={"policy": "toy"}, progress=False)
    card = store.card
    # Lengths 2, 3, 4, 5: 14 steps, returns equal lengths, episodes 0 and 2 succeed.
    assert card["episodes"] == 4 and card["steps"] == 14
    assert card["return_mean"] == pytest.approx(3.5)
    assert card["return_min"] == 2 and card["return_max"] == 5
    assert card["success_rate"] == pytest.approx(0.5)
    assert card["truncations"] == 4 and card["terminals"] == 0
    assert card["policy"] == "toy" and "wall_time_s" in card
    assert store.attrs["env_id"] == "toy" and "command" in store.attrs


def test_resume_after_interruption_equals_fresh_run(tmp_path):
    def failing(i: int) -> dict[str, np.ndarray]:
        if i == 2:
            raise RuntimeError("interrupted")
        return _episode(i)

    out = tmp_path / "r.zarr"
    with pytest.raises(RuntimeError):
        write_dataset(out, failing, episodes=4, attrs={}, card={}, progress=False)
    assert not out.exists() and partial_path(out).exists()
    resumed = write_dataset(out, _episode, episodes=4, attrs={}, card={}, progress=False)
    assert resumed.card["resumed_from_episode"] == 2
    fresh = write_dataset(tmp_path / "f.zarr", _episode, episodes=4, attrs={}, card={}, progress=False)
    for i in range(4):
        np.testing.assert_array_equal(resumed.episode(i)["obs"], fresh.episode(i)["obs"])
    assert EpisodeStore.open(out).num_steps == 14


def test_step_budget_stops_early(tmp_path):
    store = write_dataset(tmp_path / "s.zarr", _episode, episodes=100, attrs={}, card={}, progress=False,
                          stop_after_steps=6)
    # 2 + 3 = 5 < 6, then 4 more: the store stops once it holds at least 6 steps.
    assert store.num_episodes == 3 and store.num_steps == 9


def test_rejects_bad_arguments(tmp_path):
    with pytest.raises(ValueError, match="episodes"):
        write_dataset(tmp_path / "x.zarr", _episode, episodes=0, attrs={}, card={}, progress=False)
    write_dataset(tmp_path / "y.zarr", _episode, episodes=1, attrs={}, card={}, progress=False)
    with pytest.raises(FileExistsError):
        write_dataset(tmp_path / "y.zarr", _episode, episodes=1, attrs={}, card={}, progress=False)
