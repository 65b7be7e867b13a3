"""``make_dataset.py NAME --out DIR`` dispatch and error handling."""

import pytest

from dmzoo.data.generate.registry import DATASETS, main
from dmzoo.data.store import EpisodeStore


def test_registry_names_every_required_dataset():
    for name in ("pusht_state", "pusht_keypoints", "pointmaze_umaze", "pointmaze_medium_noisy", "pointmaze_large",
                 "hopper_medium", "hopper_medium_replay", "hopper_expert"):
        assert name in DATASETS


def test_unknown_name_and_misplaced_option_fail_with_one_line(tmp_path, capsys):
    assert main(["pong", "--out", str(tmp_path)]) == 2
    assert "unknown dataset 'pong'" in capsys.readouterr().err
    assert main(["pusht_state", "--out", str(tmp_path), "--steps", "10"]) == 2
    assert "--steps" in capsys.readouterr().err


def test_cli_writes_a_store_and_refuses_to_overwrite(tmp_path, capsys):
    pytest.importorskip("gymnasium_robotics")
    assert main(["pointmaze_umaze", "--out", str(tmp_path), "--episodes", "1", "--no-progress"]) == 0
    store = EpisodeStore.open(tmp_path / "pointmaze_umaze.zarr")
    assert store.num_episodes == 1 and store.num_steps == 1000
    assert "wrote" in capsys.readouterr().out
    assert main(["pointmaze_umaze", "--out", str(tmp_path), "--episodes", "1", "--no-progress"]) == 1
    assert "already exists" in capsys.readouterr().err
