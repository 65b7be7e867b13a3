"""``dmzoo data import|info``: end to end on a small D4RL file; one-line errors."""

from __future__ import annotations

import json

import h5py
import numpy as np

from dmzoo.cli import main as dmzoo_main
from dmzoo.data.cli import main
from dmzoo.data.store import EpisodeStore


def _d4rl(path, n=12):
    rng = np.random.default_rng(0)
    with h5py.File(path, "w") as f:
        f["observations"] = rng.normal(size=(n, 3)).astype(np.float32)
        f["actions"] = rng.normal(size=(n, 2)).astype(np.float32)
        f["rewards"] = np.ones(n, dtype=np.float32)
        f["terminals"] = np.zeros(n, dtype=bool)
        timeouts = np.zeros(n, dtype=bool)
        timeouts[[3, n - 1]] = True
        f["timeouts"] = timeouts
    return path


def test_import_then_info(tmp_path, capsys):
    src = _d4rl(tmp_path / "toy.hdf5")
    out = tmp_path / "toy.zarr"
    assert main(["import", str(src), str(out), "--env-id", "Toy-v0"]) == 0
    assert "2 episodes, 12 steps" in capsys.readouterr().out
    s = EpisodeStore.open(out)
    assert s.attrs["command"].startswith("dmzoo data import") and s.attrs["env_id"] == "Toy-v0"
    assert dmzoo_main(["data", "info", str(out), "--verify"]) == 0
    text = capsys.readouterr().out
    assert "episodes  2  steps 12" in text and "checksum  ok" in text and "return_mean=6" in text
    assert main(["info", str(out), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["keys"]["obs"]["shape"] == [3] and report["keys"]["reward"]["stats"]["mean"] == [1.0]


def test_errors_are_one_line(tmp_path, capsys):
    assert main(["info", str(tmp_path / "missing.zarr")]) == 1
    err = capsys.readouterr().err
    assert err.startswith("error:") and err.count("\n") == 1
    src = _d4rl(tmp_path / "toy.hdf5")
    assert main(["import", str(src), str(tmp_path / "o.zarr"), "--filter-key", "train"]) == 1
    assert "--filter-key do not apply to format 'd4rl'" in capsys.readouterr().err
    main(["import", str(src), str(tmp_path / "o.zarr")])
    capsys.readouterr()
    assert main(["import", str(src), str(tmp_path / "o.zarr")]) == 1
    assert "already exists" in capsys.readouterr().err
