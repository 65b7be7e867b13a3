"""Converters: small files written in each source's exact layout round-trip; bad files leave nothing."""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest
import zarr

from dmzoo.data.converters import convert, detect_format
from dmzoo.data.store import EpisodeStore, partial_path

RNG = np.random.default_rng(0)


def _assert_nothing_written(out):
    assert not out.exists() and not partial_path(out).exists()


# ---------------------------------------------------------------- D4RL
def _d4rl_arrays(n=23):
    obs = RNG.normal(size=(n, 4)).astype(np.float32)
    terminals = np.zeros(n, dtype=bool)
    timeouts = np.zeros(n, dtype=bool)
    terminals[4] = True    # episode 0: steps 0-4, ends in a true terminal
    timeouts[14] = True    # episode 1: steps 5-14, cut by the time limit
    return {"observations": obs, "actions": RNG.uniform(-1, 1, (n, 2)).astype(np.float32),
            "rewards": RNG.normal(size=n).astype(np.float32), "terminals": terminals, "timeouts": timeouts,
            "next_observations": obs + 1.0, "infos/qpos": RNG.normal(size=(n, 3)).astype(np.float32)}


def _write_d4rl(path, arrays):
    with h5py.File(path, "w") as f:
        for k, v in arrays.items():
            f.create_dataset(k, data=v)
        f.create_dataset("metadata/algorithm", data="SAC")
        f.attrs["env_id"] = "hopper-medium-v2"
    return path


def test_d4rl_round_trip(tmp_path):
    arrays = _d4rl_arrays()
    src = _write_d4rl(tmp_path / "hopper.hdf5", arrays)
    assert detect_format(src) == "d4rl"
    s = convert(src, tmp_path / "hopper.zarr")
    assert s.num_episodes == 3 and s.episode_lengths.tolist() == [5, 10, 8]  # 8 trailing steps: truncated
    assert s.keys == ["action", "info/qpos", "next_obs", "obs", "reward", "terminal", "truncated"]
    mem = s.load_memory()
    np.testing.assert_array_equal(mem["obs"], arrays["observations"])
    np.testing.assert_array_equal(mem["next_obs"], arrays["next_observations"])
    np.testing.assert_array_equal(mem["info/qpos"], arrays["infos/qpos"])
    np.testing.assert_array_equal(mem["reward"], arrays["rewards"])
    assert np.nonzero(mem["terminal"])[0].tolist() == [4]
    assert np.nonzero(mem["truncated"])[0].tolist() == [14, 22]  # the time-out is truncation, not termination
    assert s.attrs["env_id"] == "hopper-medium-v2" and s.attrs["source_metadata"]["algorithm"] == "SAC"
    returns = [arrays["rewards"][a:b].astype(np.float64).sum() for a, b in ((0, 5), (5, 15), (15, 23))]
    assert s.card["return_mean"] == pytest.approx(np.mean(returns), rel=1e-6)
    assert s.card["terminal_episodes"] == 1 and s.card["truncated_episodes"] == 2
    EpisodeStore.open(tmp_path / "hopper.zarr", verify=True)


def _drop(arrays, key):
    arrays.pop(key)
    return arrays


@pytest.mark.parametrize("mutate, match", [
    (lambda a: _drop(a, "actions"), "actions"),
    (lambda a: {**a, "rewards": a["rewards"][:-1]}, "rows"),
    (lambda a: {**a, "observations": np.where(np.arange(23)[:, None] == 7, np.nan, a["observations"])}, "NaN"),
    (lambda a: {**a, "terminals": np.full(23, 0.5)}, "terminals"),
    (lambda a: {**a, "observations": np.array([b"x"] * 23)}, "strings"),
    (lambda a: {k: v[:0] for k, v in a.items()}, "no steps"),
])
def test_d4rl_malformed(tmp_path, mutate, match):
    src = _write_d4rl(tmp_path / "bad.hdf5", mutate(_d4rl_arrays()))
    out = tmp_path / "bad.zarr"
    with pytest.raises(ValueError, match=match):
        convert(src, out, format="d4rl")
    _assert_nothing_written(out)


# ---------------------------------------------------------------- Minari
def _minari_episode(t, dict_obs=False, info_rows=None):
    ep = {"actions": RNG.uniform(-1, 1, (t, 2)).astype(np.float32), "rewards": RNG.normal(size=t),
          "terminations": np.zeros(t, dtype=bool), "truncations": np.zeros(t, dtype=bool)}
    ep["truncations"][-1] = True
    if dict_obs:
        ep["observations"] = {"observation": RNG.normal(size=(t + 1, 4)), "desired_goal": RNG.normal(size=(t + 1, 2)),
                              "achieved_goal": RNG.normal(size=(t + 1, 2))}
    else:
        ep["observations"] = RNG.normal(size=(t + 1, 3)).astype(np.float32)
    ep["infos"] = {"success": RNG.integers(0, 2, (t + 1 if info_rows is None else info_rows,)).astype(bool)}
    return ep


def _write_group(group, tree):
    for k, v in tree.items():
        if isinstance(v, dict):
            _write_group(group.create_group(k), v)
        else:
            group.create_dataset(k, data=v)


def _write_minari(root, episodes, metadata=True):
    data = root / "data"
    data.mkdir(parents=True)
    with h5py.File(data / "main_data.hdf5", "w") as f:
        for i, ep in enumerate(episodes):
            g = f.create_group(f"episode_{i}")
            g.attrs["id"] = i
            g.attrs["total_steps"] = len(ep["actions"])
            _write_group(g, ep)
    if metadata:
        spec = json.dumps({"id": "PointMaze_UMaze-v3", "entry_point": "x"})
        (data / "metadata.json").write_text(json.dumps({"dataset_id": "D4RL/pointmaze/umaze-v2", "env_spec": spec,
                                                         "total_episodes": len(episodes), "minari_version": "0.5.4"}))
    return root


def test_minari_round_trip_box_and_dict(tmp_path):
    eps = [_minari_episode(t) for t in (6, 3, 9)]
    src = _write_minari(tmp_path / "box-v0", eps)
    assert detect_format(src) == "minari"
    s = convert(src, tmp_path / "box.zarr")
    assert s.episode_lengths.tolist() == [6, 3, 9] and s.attrs["env_id"] == "PointMaze_UMaze-v3"
    for i, ep in enumerate(eps):
        got = s.episode(i)
        np.testing.assert_array_equal(got["obs"], ep["observations"][:-1])
        np.testing.assert_array_equal(got["next_obs"], ep["observations"][1:])
        np.testing.assert_array_equal(got["action"], ep["actions"])
        np.testing.assert_array_equal(got["reward"], ep["rewards"])
        np.testing.assert_array_equal(got["info/success"], ep["infos"]["success"][1:])  # row 0 is the reset info
        assert got["truncated"][-1] and not got["terminal"].any()

    deps = [_minari_episode(t, dict_obs=True, info_rows=t) for t in (4, 5)]
    dsrc = _write_minari(tmp_path / "dict-v0", deps, metadata=False)
    d = convert(dsrc / "data" / "main_data.hdf5", tmp_path / "dict.zarr", obs_keys=["observation", "desired_goal"])
    ep = d.episode(1)
    want = np.concatenate([deps[1]["observations"]["observation"], deps[1]["observations"]["desired_goal"]], axis=1)
    np.testing.assert_allclose(ep["obs"], want[:-1].astype(np.float32))
    np.testing.assert_array_equal(ep["info/obs/achieved_goal"], deps[1]["observations"]["achieved_goal"][:-1])
    np.testing.assert_array_equal(ep["info/success"], deps[1]["infos"]["success"])  # T rows: kept as is
    assert d.card["success_rate"] == pytest.approx(np.mean([e["infos"]["success"].any() for e in deps]))


@pytest.mark.parametrize("mutate, match", [
    (lambda e: {**e, "observations": e["observations"][:-1]}, "T\\+1"),
    (lambda e: {k: v for k, v in e.items() if k != "rewards"}, "rewards"),
    (lambda e: {k: (v[:0] if k != "observations" else v[:1]) for k, v in e.items() if k != "infos"}, "no steps"),
    (lambda e: {**e, "actions": np.full_like(e["actions"], np.inf)}, "NaN or inf"),
    (lambda e: {**e, "terminations": np.full(len(e["actions"]), 3)}, "bool"),
])
def test_minari_malformed(tmp_path, mutate, match):
    eps = [_minari_episode(5), mutate(_minari_episode(4))]
    src = _write_minari(tmp_path / "bad-v0", eps)
    out = tmp_path / "bad.zarr"
    with pytest.raises(ValueError, match=match):
        convert(src, out)
    _assert_nothing_written(out)


def test_minari_missing_layout(tmp_path):
    (tmp_path / "empty-v0").mkdir()
    with pytest.raises(FileNotFoundError, match="main_data"):
        convert(tmp_path / "empty-v0", tmp_path / "x.zarr", format="minari")
    src = _write_minari(tmp_path / "none-v0", [])
    with pytest.raises(ValueError, match="no episode"):
        convert(src, tmp_path / "y.zarr")
    _assert_nothing_written(tmp_path / "y.zarr")


# ---------------------------------------------------------------- Robomimic
def _write_robomimic(path, lengths=(5, 7, 4), broken=None):
    with h5py.File(path, "w") as f:
        data = f.create_group("data")
        data.attrs["env_args"] = json.dumps({"env_name": "Lift", "type": 1, "env_kwargs": {"control_freq": 20}})
        data.attrs["total"] = int(sum(lengths))
        demos = {}
        for i, t in enumerate(lengths):
            g = data.create_group(f"demo_{i}")
            g.attrs["num_samples"] = t
            g.attrs["model_file"] = "<mujoco/>"
            ep = {"actions": RNG.uniform(-1, 1, (t, 7)), "rewards": np.r_[np.zeros(t - 1), 1.0 if i != 1 else 0.0],
                  "dones": np.r_[np.zeros(t - 1), 1 if i != 1 else 0].astype(np.int64), "states": RNG.normal(size=(t, 9)),
                  "obs": {"robot0_eef_pos": RNG.normal(size=(t, 3)), "object": RNG.normal(size=(t, 10)),
                          "agentview_image": RNG.integers(0, 255, (t, 8, 8, 3), dtype=np.uint8)}}
            ep["next_obs"] = {k: v + 1 for k, v in ep["obs"].items()}
            if broken and i == 1:
                broken(ep)
            _write_group(g, ep)
            demos[f"demo_{i}"] = ep
        mask = f.create_group("mask")
        mask.create_dataset("train", data=np.array([b"demo_0", b"demo_2"]))
        mask.create_dataset("valid", data=np.array([b"demo_1"]))
    return demos


def test_robomimic_round_trip_with_images_and_filter_key(tmp_path):
    src = tmp_path / "lift.hdf5"
    demos = _write_robomimic(src)
    assert detect_format(src) == "robomimic"
    s = convert(src, tmp_path / "lift.zarr", low_dim_keys=["robot0_eef_pos", "object"])
    assert s.episode_lengths.tolist() == [5, 7, 4] and s.attrs["env_id"] == "Lift"
    assert s.attrs["image_keys"] == ["agentview_image"] and s.attrs["env_args"]["env_kwargs"]["control_freq"] == 20
    for i in range(3):
        ep, ref = s.episode(i), demos[f"demo_{i}"]
        np.testing.assert_array_equal(ep["agentview_image"], ref["obs"]["agentview_image"])
        np.testing.assert_allclose(ep["obs"], np.concatenate([ref["obs"]["robot0_eef_pos"], ref["obs"]["object"]],
                                                             axis=1).astype(np.float32))
        np.testing.assert_allclose(ep["next_obs"][:, :3], (ref["obs"]["robot0_eef_pos"] + 1).astype(np.float32))
        np.testing.assert_array_equal(ep["info/states"], ref["states"])
        np.testing.assert_array_equal(ep["action"], ref["actions"])
        assert ep["terminal"][-1] == (i != 1) and ep["truncated"][-1] == (i == 1)
    assert s.card["success_rate"] == pytest.approx(2 / 3)

    train = convert(src, tmp_path / "train.zarr", filter_key="train", obs_keys=["object"])
    assert train.attrs["demos"] == ["demo_0", "demo_2"] and train.episode_lengths.tolist() == [5, 4]
    assert "agentview_image" not in train.keys and train.episode(1)["obs"].shape == (4, 10)


@pytest.mark.parametrize("broken, kwargs, match", [
    (None, {"filter_key": "20_percent"}, "filter key '20_percent' not found; available: \\['train', 'valid'\\]"),
    (None, {"obs_keys": ["eye_in_hand_image"]}, "eye_in_hand_image"),
    (lambda ep: ep.pop("actions"), {}, "actions"),
    (lambda ep: ep["obs"].update(object=ep["obs"]["object"][:-2]), {}, "rows"),
    (lambda ep: ep["obs"]["object"].__setitem__((0, 0), np.nan), {}, "NaN"),
    (lambda ep: ep.update(dones=np.full(len(ep["dones"]), 0.3)), {}, "bool"),
])
def test_robomimic_malformed(tmp_path, broken, kwargs, match):
    src = tmp_path / "bad.hdf5"
    _write_robomimic(src, broken=broken)
    out = tmp_path / "bad.zarr"
    with pytest.raises(ValueError, match=match):
        convert(src, out, **kwargs)
    _assert_nothing_written(out)


# ---------------------------------------------------------------- diffusion_policy zarr
def _write_pusht_zarr(path, lengths=(6, 4, 8), nan=False):
    import numcodecs

    n = int(sum(lengths))
    comp = numcodecs.Blosc(cname="lz4", clevel=5)
    g = zarr.open_group(path, mode="w", zarr_format=2)
    arrays = {"state": RNG.uniform(0, 512, (n, 5)).astype(np.float32), "action": RNG.uniform(0, 512, (n, 2)),
              "keypoint": RNG.uniform(0, 512, (n, 9, 2)).astype(np.float32),
              "img": RNG.integers(0, 255, (n, 16, 16, 3), dtype=np.uint8), "n_contacts": np.zeros((n, 1))}
    if nan:
        arrays["state"][3, 1] = np.nan
    for k, v in arrays.items():
        g.create_array(f"data/{k}", data=v, chunks=(5,) + v.shape[1:], compressors=comp)
    g.create_array("meta/episode_ends", data=np.cumsum(lengths).astype(np.int64), compressors=comp)
    return arrays


def test_diffusion_policy_zarr_round_trip(tmp_path):
    src = tmp_path / "pusht_cchi_v7_replay.zarr"
    arrays = _write_pusht_zarr(src)
    assert detect_format(src) == "diffusion_policy"
    s = convert(src, tmp_path / "pusht.zarr", env_id="gym_pusht/PushT-v0")
    assert s.keys == sorted(arrays) and s.episode_ends.tolist() == [6, 10, 18]
    mem = s.load_memory()
    for k, v in arrays.items():
        np.testing.assert_array_equal(mem[k], v)
    assert s.attrs["env_id"] == "gym_pusht/PushT-v0" and s.attrs["dmzoo_format"] == 1
    renamed = convert(src, tmp_path / "r.zarr", keys=["state", "action"], rename={"state": "obs"})
    assert renamed.keys == ["action", "obs"]


def test_diffusion_policy_zarr_malformed(tmp_path):
    src = tmp_path / "nan.zarr"
    _write_pusht_zarr(src, nan=True)
    with pytest.raises(ValueError, match="'state' contains NaN"):
        convert(src, tmp_path / "out.zarr")
    _assert_nothing_written(tmp_path / "out.zarr")
    ragged = tmp_path / "ragged.zarr"
    _write_pusht_zarr(ragged)
    zarr.open_group(ragged, mode="r+")["meta/episode_ends"][:] = [6, 10, 19]
    with pytest.raises(ValueError, match="rows"):
        convert(ragged, tmp_path / "out2.zarr")
    _assert_nothing_written(tmp_path / "out2.zarr")


def test_convert_refuses_existing_output_and_unknown_formats(tmp_path):
    src = _write_d4rl(tmp_path / "h.hdf5", _d4rl_arrays())
    convert(src, tmp_path / "h.zarr")
    with pytest.raises(FileExistsError):
        convert(src, tmp_path / "h.zarr")
    (tmp_path / "junk.hdf5").write_bytes(b"not hdf5")
    with pytest.raises(ValueError, match="not an HDF5"):
        detect_format(tmp_path / "junk.hdf5")
    with pytest.raises(ValueError, match="format must be"):
        convert(src, tmp_path / "z.zarr", format="rlds")
    with pytest.raises(TypeError):
        convert(src, tmp_path / "z.zarr", filter_kee="train")
