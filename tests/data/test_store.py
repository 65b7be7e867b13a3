"""Episode store: round trip, atomic writes, resume, validation of inconsistent stores."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import zarr

from dmzoo.data.store import EpisodeStore, partial_path

from data_helpers import make_episode


def _write(path, lengths=(4, 6, 3), **kwargs):
    with EpisodeStore.create(path, attrs={"source": "unit", "env_id": "Toy-v0", "command": "pytest"}, **kwargs) as st:
        for i, n in enumerate(lengths):
            st.append_episode(make_episode(n, offset=100.0 * i, terminal=i == 0))
        st.set_card({"episodes": len(lengths)})
    return path


def test_round_trip_values_and_metadata(tmp_path):
    path = _write(tmp_path / "toy.zarr")
    s = EpisodeStore.open(path, verify=True)
    assert s.num_episodes == 3 and s.num_steps == 13
    assert s.keys == ["action", "obs", "reward", "terminal", "truncated"]
    np.testing.assert_array_equal(s.episode_ends, [4, 10, 13])
    for i, n in enumerate((4, 6, 3)):
        ep = s.episode(i)
        ref = make_episode(n, offset=100.0 * i, terminal=i == 0)
        for k in ref:
            np.testing.assert_array_equal(ep[k], ref[k])
            assert ep[k].dtype == ref[k].dtype
    mem = s.load_memory()
    assert mem["obs"].shape == (13, 3)
    assert s.attrs["env_id"] == "Toy-v0" and s.attrs["num_steps"] == 13
    assert s.card == {"episodes": 3}
    assert json.loads((path / "card.json").read_text()) == {"episodes": 3}
    assert "Toy-v0" in (path / "README.md").read_text()
    assert not partial_path(path).exists()


def test_bulk_append_equals_per_episode(tmp_path):
    eps = [make_episode(n, offset=10.0 * i) for i, n in enumerate((2, 5))]
    with EpisodeStore.create(tmp_path / "bulk.zarr") as st:
        st.append_episodes({k: np.concatenate([e[k] for e in eps]) for k in eps[0]}, [2, 5])
    a = EpisodeStore.open(tmp_path / "bulk.zarr")
    with EpisodeStore.create(tmp_path / "one.zarr") as st:
        for e in eps:
            st.append_episode(e)
    b = EpisodeStore.open(tmp_path / "one.zarr")
    assert a.checksum()["total"] == b.checksum()["total"]


def test_interrupted_write_leaves_partial_and_resumes(tmp_path):
    path = tmp_path / "gen.zarr"
    with pytest.raises(RuntimeError):
        with EpisodeStore.create(path) as st:
            st.append_episode(make_episode(5))
            st.append_episode(make_episode(7))
            raise RuntimeError("simulated crash")
    assert not path.exists() and partial_path(path).exists()
    with pytest.raises(FileNotFoundError, match="resume"):
        EpisodeStore.open(path)
    # Simulate a crash in the middle of an append: data rows written, episode_ends not yet.
    g = zarr.open_group(partial_path(path), mode="r+")
    g["data/obs"].resize((15, 3))
    with EpisodeStore.create(path, resume=True) as st:
        assert st.num_episodes == 2 and st.num_steps == 12
        st.append_episode(make_episode(2))
    s = EpisodeStore.open(path, verify=True)
    np.testing.assert_array_equal(s.episode_ends, [5, 12, 14])


def test_no_resume_discards_stale_partial(tmp_path):
    path = tmp_path / "gen.zarr"
    with pytest.raises(RuntimeError):
        with EpisodeStore.create(path) as st:
            st.append_episode(make_episode(5))
            raise RuntimeError
    with EpisodeStore.create(path) as st:
        assert st.num_episodes == 0
        st.append_episode(make_episode(2))
    assert EpisodeStore.open(path).num_steps == 2


def test_keep_partial_on_error_false_removes_everything(tmp_path):
    path = tmp_path / "conv.zarr"
    with pytest.raises(ValueError):
        with EpisodeStore.create(path, keep_partial_on_error=False) as st:
            st.append_episode(make_episode(3))
            st.append_episode({"obs": np.zeros((0, 3))})
    assert not path.exists() and not partial_path(path).exists()


def test_overwrite_rules(tmp_path):
    path = _write(tmp_path / "toy.zarr")
    with pytest.raises(FileExistsError, match="overwrite"):
        EpisodeStore.create(path)
    _write(path, lengths=(2,), overwrite=True)
    assert EpisodeStore.open(path).num_steps == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == ["toy.zarr"]


def test_empty_store_is_refused(tmp_path):
    with pytest.raises(ValueError, match="no episodes"):
        with EpisodeStore.create(tmp_path / "e.zarr", keep_partial_on_error=False):
            pass
    assert not (tmp_path / "e.zarr").exists()


@pytest.mark.parametrize("episode, match", [
    ({"obs": np.zeros((0, 3))}, "empty"),
    ({"obs": np.zeros((3, 2)), "action": np.zeros((4, 2))}, "different lengths"),
    ({"obs": np.array([[0.0, np.nan]])}, "NaN"),
    ({"obs": np.array([[0.0, np.inf]])}, "NaN or inf"),
    ({"obs": np.array([["a", "b"]])}, "dtype"),
    ({"terminal": np.array([0.5, 1.0])}, "bool"),
    ({"obs": np.zeros(3)}, "shape"),
    ({"reward": np.zeros((3, 1))}, "shape"),
    ({"obs": np.float32(1.0)}, "scalar"),
])
def test_malformed_episodes(tmp_path, episode, match):
    with EpisodeStore.create(tmp_path / "bad.zarr", keep_partial_on_error=False) as st:
        with pytest.raises(ValueError, match=match):
            st.append_episode(episode)
        st.append_episode(make_episode(2))


def test_episode_key_and_shape_consistency(tmp_path):
    with EpisodeStore.create(tmp_path / "k.zarr") as st:
        st.append_episode(make_episode(3))
        with pytest.raises(ValueError, match="missing"):
            st.append_episode({"obs": np.zeros((2, 3), np.float32)})
        bad = make_episode(3, obs_dim=4)
        with pytest.raises(ValueError, match="per-step shape"):
            st.append_episode(bad)
        wrong_dtype = make_episode(3)
        wrong_dtype["terminal"] = np.zeros(3, np.float32) + 2.0
        with pytest.raises(ValueError, match="bool"):
            st.append_episode(wrong_dtype)


def test_inconsistent_stores_fail_to_open(tmp_path):
    path = _write(tmp_path / "toy.zarr")
    broken = tmp_path / "ends.zarr"
    shutil.copytree(path, broken)
    zarr.open_group(broken, mode="r+")["meta/episode_ends"][:] = [4, 3, 13]
    with pytest.raises(ValueError, match="strictly increasing"):
        EpisodeStore.open(broken)

    ragged = tmp_path / "ragged.zarr"
    shutil.copytree(path, ragged)
    zarr.open_group(ragged, mode="r+")["data/reward"].resize((12,))
    with pytest.raises(ValueError, match="reward"):
        EpisodeStore.open(ragged)

    truncated = tmp_path / "trunc.zarr"
    shutil.copytree(path, truncated)
    for chunk in (truncated / "data" / "obs" / "c").rglob("*"):
        if chunk.is_file():
            chunk.unlink()
    with pytest.raises(ValueError, match="truncated"):
        EpisodeStore.open(truncated)

    corrupt = tmp_path / "corrupt.zarr"
    shutil.copytree(path, corrupt)
    zarr.open_group(corrupt, mode="r+")["data/obs"][0, 0] = 42.0
    EpisodeStore.open(corrupt)  # structure is fine...
    with pytest.raises(ValueError, match="checksum mismatch in \\['obs'\\]"):
        EpisodeStore.open(corrupt, verify=True)  # ...but the contents changed

    with pytest.raises(FileNotFoundError):
        EpisodeStore.open(tmp_path / "missing.zarr")
    (tmp_path / "notzarr").mkdir()
    with pytest.raises(ValueError):
        EpisodeStore.open(tmp_path / "notzarr")


def _write_replay_buffer_v2(group: zarr.Group, lengths) -> None:
    """Write a zarr v2 group in diffusion_policy's ReplayBuffer layout (Blosc-compressed)."""
    import numcodecs

    comp = numcodecs.Blosc(cname="lz4", clevel=5, shuffle=numcodecs.Blosc.NOSHUFFLE)
    n = int(sum(lengths))
    rng = np.random.default_rng(0)
    data = group.create_group("data")
    data.create_array("state", data=rng.normal(size=(n, 5)).astype(np.float32), chunks=(8, 5), compressors=comp)
    data.create_array("action", data=rng.normal(size=(n, 2)).astype(np.float32), chunks=(8, 2), compressors=comp)
    data.create_array("img", data=rng.integers(0, 255, (n, 8, 8, 3), dtype=np.uint8), chunks=(8, 8, 8, 3),
                      compressors=comp)
    group.create_group("meta").create_array("episode_ends", data=np.cumsum(lengths).astype(np.int64),
                                            compressors=comp)


def test_opens_diffusion_policy_v2_folder_and_zip(tmp_path):
    folder = tmp_path / "pusht_replay.zarr"
    _write_replay_buffer_v2(zarr.open_group(folder, mode="w", zarr_format=2), [5, 9, 6])
    s = EpisodeStore.open(folder)
    assert s.num_episodes == 3 and s.num_steps == 20 and s.keys == ["action", "img", "state"]
    assert s.episode(1)["img"].shape == (9, 8, 8, 3)

    zip_path = tmp_path / "pusht_replay.zarr.zip"
    zs = zarr.storage.ZipStore(zip_path, mode="w")
    _write_replay_buffer_v2(zarr.open_group(zs, mode="w", zarr_format=2), [5, 9, 6])
    zs.close()
    z = EpisodeStore.open(zip_path)
    np.testing.assert_array_equal(z.load_memory(["state"])["state"], s.load_memory(["state"])["state"])
    z.close()
