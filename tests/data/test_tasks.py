"""Dataset names resolve to stores in the dataset root; unknown names say where they looked."""

from __future__ import annotations

import pytest

from dmzoo.data.tasks import resolve_dataset


def test_names_aliases_and_paths(tmp_path, monkeypatch):
    for name in ("hopper_medium.zarr", "pointmaze_umaze.zarr", "robomimic_lift_ph.zarr"):
        (tmp_path / name).mkdir()
    monkeypatch.setenv("DMZOO_DATA_DIR", str(tmp_path))
    assert resolve_dataset("hopper") == tmp_path / "hopper_medium.zarr"          # task name
    assert resolve_dataset("hopper-medium") == tmp_path / "hopper_medium.zarr"   # D4RL-style name
    assert resolve_dataset("maze2d-umaze") == tmp_path / "pointmaze_umaze.zarr"
    assert resolve_dataset("robomimic-lift-ph") == tmp_path / "robomimic_lift_ph.zarr"
    assert resolve_dataset(tmp_path / "hopper_medium.zarr") == tmp_path / "hopper_medium.zarr"
    with pytest.raises(FileNotFoundError, match="walker2d_medium.zarr"):
        resolve_dataset("walker2d")
    with pytest.raises(FileNotFoundError, match="does not exist"):
        resolve_dataset(str(tmp_path / "nope.zarr"))
