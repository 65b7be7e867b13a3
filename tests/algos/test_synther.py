"""SynthER and ``dmzoo synthesize``: output stores, next_obs through TransitionDataModule, normaliser,
export, a learning check on a known Gaussian transition distribution, and the command's errors."""

from __future__ import annotations

from pathlib import Path

import lightning as L
import numpy as np
import pytest
import torch

from dmzoo.algos import build_algorithm, load_export, save_export
from dmzoo.algos.synthesize import main, upsample_dataset
from dmzoo.data.datamodule import TransitionDataModule
from dmzoo.data.store import EpisodeStore

OBS, ACT = 3, 2
TINY_NET = {"emb_dim": 16, "hidden_dim": 32, "n_blocks": 1, "dropout": 0.0}


def write_transition_store(path: Path, with_next_obs: bool, episodes: int = 6, length: int = 12,
                           seed: int = 0) -> Path:
    """Random-walk episodes; odd episodes end terminal, even ones truncated."""
    rng = np.random.default_rng(seed)
    with EpisodeStore.create(path, attrs={"source": "unit", "env_id": "Toy-v0"}) as store:
        for e in range(episodes):
            obs = np.cumsum(rng.normal(0, 1, (length + 1, OBS)), axis=0).astype(np.float32)
            terminal, truncated = np.zeros(length, bool), np.zeros(length, bool)
            (terminal if e % 2 else truncated)[-1] = True
            ep = {"obs": obs[:-1], "action": rng.uniform(-1, 1, (length, ACT)).astype(np.float32),
                  "reward": rng.normal(0, 1, length).astype(np.float32), "terminal": terminal,
                  "truncated": truncated}
            if with_next_obs:
                ep["next_obs"] = obs[1:]
            store.append_episode(ep)
    return path


def tiny_synther(store_path: Path, **params) -> object:
    module = build_algorithm("synther", {"obs_dim": OBS, "action_dim": ACT, "network_params": TINY_NET,
                                         "sampling": {"steps": 4}, **params})
    dm = TransitionDataModule(store_path, batch_size=16)
    module.fit_normalizers(dm)
    return module


@pytest.fixture(scope="module")
def stores(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("synther")
    return {"next": write_transition_store(root / "with_next.zarr", True),
            "rows": write_transition_store(root / "rows.zarr", False, seed=1)}


def test_synthetic_store_has_source_layout_and_size(stores: dict[str, Path], tmp_path: Path) -> None:
    module = tiny_synther(stores["next"])
    out = upsample_dataset(module, stores["next"], tmp_path / "syn.zarr", 50, mix="synthetic", seed=3)
    src, new = EpisodeStore.open(stores["next"]), EpisodeStore.open(out, verify=True)
    assert new.keys == src.keys
    assert new.shapes() == src.shapes()  # per-step shapes and dtypes
    assert new.num_steps == 50 and np.all(new.episode_lengths == 1)
    data = new.load_memory()
    assert not data["truncated"].any()
    assert data["terminal"].dtype == np.bool_
    assert np.all(data["action"] >= -1.0) and np.all(data["action"] <= 1.0)
    card = new.card
    assert card["synthetic_steps"] == 50 and card["real_steps"] == 0 and card["kind"] == "synthetic"
    assert card["source_store"] == str(stores["next"])
    assert card["source_checksum"] == src.attrs["checksum"]["total"]
    assert card["synthesizer"]["algorithm"] == "synther"
    assert new.attrs["env_id"] == "Toy-v0"


def test_next_obs_through_datamodule_is_the_synthesised_one(stores: dict[str, Path], tmp_path: Path) -> None:
    module = tiny_synther(stores["next"])
    out = upsample_dataset(module, stores["next"], tmp_path / "syn.zarr", 40, seed=7, batch_size=16)
    # the same seed and chunking draw the same transitions again
    expected = module.synthesize(40, generator=torch.Generator().manual_seed(7), batch_size=16)
    dm = TransitionDataModule(out, batch_size=8)
    dm.setup("fit")
    ds = dm.train_dataset
    assert len(ds) == 40  # no step dropped: every one-step episode has its stored s'
    batch = ds.__getitems__(np.arange(40))
    np.testing.assert_array_equal(batch["next_obs"], expected["next_obs"])
    np.testing.assert_array_equal(batch["obs"], expected["obs"])
    np.testing.assert_array_equal(batch["reward"][:, 0], expected["reward"])
    np.testing.assert_array_equal(batch["terminal"][:, 0], expected["terminal"].astype(np.float32))
    # and s' is not the next row's s
    assert not np.allclose(batch["next_obs"][:-1], batch["obs"][1:])


def test_augmented_keeps_real_episodes_and_adds_next_obs(stores: dict[str, Path], tmp_path: Path) -> None:
    src = EpisodeStore.open(stores["rows"])
    assert "next_obs" not in src.keys
    # 6 episodes x 12 steps; the 3 truncated episodes lose their last step (no successor)
    real = src.num_steps - 3
    module = tiny_synther(stores["rows"])
    out = upsample_dataset(module, stores["rows"], tmp_path / "aug.zarr", src.num_steps + 20, mix="augmented")
    new = EpisodeStore.open(out)
    assert set(new.keys) == set(src.keys) | {"next_obs"}
    assert new.num_steps == src.num_steps + 20
    assert new.card["real_steps"] == real and new.card["synthetic_steps"] == src.num_steps + 20 - real
    first = new.episode(0)
    raw = src.episode(0)  # episode 0 is truncated
    np.testing.assert_array_equal(first["obs"], raw["obs"][:-1])
    np.testing.assert_array_equal(first["next_obs"], raw["obs"][1:])
    terminal_ep, raw_t = new.episode(1), src.episode(1)  # terminal: last s' = s
    np.testing.assert_array_equal(terminal_ep["next_obs"][:-1], raw_t["obs"][1:])
    np.testing.assert_array_equal(terminal_ep["next_obs"][-1], raw_t["obs"][-1])
    assert np.all(new.episode_lengths[6:] == 1)
    # the stored next_obs agrees with what the source's own TransitionDataModule serves
    dm_src, dm_new = TransitionDataModule(stores["rows"], batch_size=4), TransitionDataModule(out, batch_size=4)
    dm_src.setup("fit")
    dm_new.setup("fit")
    a = dm_src.train_dataset.__getitems__(np.arange(real))
    b = dm_new.train_dataset.__getitems__(np.arange(real))
    for key in ("obs", "next_obs", "action", "reward", "terminal"):
        np.testing.assert_array_equal(a[key], b[key])


def test_normaliser_round_trip_and_export(stores: dict[str, Path], tmp_path: Path) -> None:
    module = tiny_synther(stores["next"])
    dm = TransitionDataModule(stores["next"], batch_size=8)
    dm.setup("fit")
    x = module.pack(dm.train_dataset.__getitems__(np.arange(len(dm.train_dataset))))
    z = module.normalizer.normalize(x)
    torch.testing.assert_close(module.normalizer.unnormalize(z), x, rtol=0, atol=1e-5)
    # the fitted statistics standardise the training data (terminal has spread here, so every column)
    torch.testing.assert_close(z.mean(0), torch.zeros(z.shape[1]), rtol=0, atol=1e-5)
    torch.testing.assert_close(z.std(0, unbiased=False), torch.ones(z.shape[1]), rtol=0, atol=1e-4)
    folder = save_export(module, tmp_path / "export")
    loaded = load_export(folder)
    torch.testing.assert_close(loaded.normalizer.mean, module.normalizer.mean)
    torch.testing.assert_close(loaded.data_max, module.data_max)
    a = module.synthesize(8, generator=torch.Generator().manual_seed(0))
    b = loaded.synthesize(8, generator=torch.Generator().manual_seed(0))
    for key in a:
        np.testing.assert_array_equal(a[key], b[key])


def test_rescaled_rewards_are_refused(stores: dict[str, Path]) -> None:
    module = build_algorithm("synther", {"obs_dim": OBS, "action_dim": ACT, "network_params": TINY_NET})
    with pytest.raises(ValueError, match="reward_normalization=None"):
        module.fit_normalizers(TransitionDataModule(stores["next"], reward_normalization="standard"))


def test_learns_a_known_gaussian_transition_distribution(tmp_path: Path) -> None:
    """s ~ N(0.5, 0.3^2), a ~ N(0, 0.2^2) independent; r = 2 s - a, s' = s + 0.5 a, never terminal.

    Mean (0.5, 0, 1, 0.5); Var(r) = 4 * 0.09 + 0.04 = 0.40; Var(s') = 0.09 + 0.25 * 0.04 = 0.10;
    Cov(s, r) = 0.18, Cov(a, r) = -0.04, Cov(s, s') = 0.09, Cov(a, s') = 0.02, Cov(r, s') = 0.17.
    """
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    n = 8000
    s, a = rng.normal(0.5, 0.3, n), rng.normal(0.0, 0.2, n)
    data = {"obs": s[:, None], "action": a[:, None], "reward": 2 * s - a, "next_obs": (s + 0.5 * a)[:, None],
            "terminal": np.zeros(n, dtype=bool)}
    path = tmp_path / "gauss.zarr"
    with EpisodeStore.create(path) as store:
        store.append_episodes({k: np.asarray(v, dtype=np.float32 if k != "terminal" else bool)
                               for k, v in data.items()}, np.ones(n, dtype=np.int64))
    module = build_algorithm("synther", {
        "obs_dim": 1, "action_dim": 1, "network_params": {"emb_dim": 32, "hidden_dim": 128, "n_blocks": 2},
        "optimizer": {"lr": 1e-3, "total_steps": 1500}, "sampling": {"steps": 32}, "seed": 0})
    dm = TransitionDataModule(path, batch_size=256, seed=0)
    module.fit_normalizers(dm)
    trainer = L.Trainer(max_steps=1500, accelerator="cpu", logger=False, enable_checkpointing=False,
                        enable_progress_bar=False, enable_model_summary=False, limit_val_batches=0)
    trainer.fit(module, datamodule=dm)
    store = upsample_dataset(module, path, tmp_path / "upsampled.zarr", 4000, seed=1)
    out = EpisodeStore.open(store).load_memory()
    # the upsampled store's normalisers (what a downstream algorithm fits) match the source's
    synth_dm = TransitionDataModule(store, batch_size=256)
    for key in ("obs", "action", "next_obs"):
        a, b = synth_dm.normalizer(key), dm.normalizer(key)
        torch.testing.assert_close(a.mean, b.mean, rtol=0, atol=0.05)
        torch.testing.assert_close(a.std, b.std, rtol=0.15, atol=0)
    x = np.stack([out["obs"][:, 0], out["action"][:, 0], out["reward"], out["next_obs"][:, 0]], axis=1)
    mean = np.array([0.5, 0.0, 1.0, 0.5])
    cov = np.array([[0.09, 0.0, 0.18, 0.09],
                    [0.0, 0.04, -0.04, 0.02],
                    [0.18, -0.04, 0.40, 0.17],
                    [0.09, 0.02, 0.17, 0.10]])
    np.testing.assert_allclose(x.mean(0), mean, atol=0.05)
    # a short run over-disperses a little (measured ~8% on the variances); 15% + 0.01 still fails a
    # model that learned the marginals but not the correlations (Cov(s, r) would be 0, not 0.18)
    np.testing.assert_allclose(np.cov(x.T), cov, rtol=0.15, atol=0.01)
    assert not out["terminal"].any()
    # the deterministic relations hold sample by sample (the model learned the joint, not marginals)
    assert np.std(out["reward"] - (2 * x[:, 0] - x[:, 1])) < 0.1
    assert np.std(out["next_obs"][:, 0] - (x[:, 0] + 0.5 * x[:, 1])) < 0.05


def test_command_writes_a_store(stores: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    folder = save_export(tiny_synther(stores["next"]), tmp_path / "export")
    out = tmp_path / "cmd.zarr"
    rc = main([f"model={folder}", f"dataset={stores['next']}", "size=30", f"out={out}", "progress=false"])
    assert rc == 0, capsys.readouterr().err
    assert EpisodeStore.open(out).num_steps == 30
    assert "dmzoo synthesize" in EpisodeStore.open(out).attrs["command"]
    # the same store again is refused without overwrite=true, then replaced with it
    assert main([f"model={folder}", f"dataset={stores['next']}", "size=30", f"out={out}", "progress=false"]) == 2
    assert "already exists" in capsys.readouterr().err
    assert main([f"model={folder}", f"dataset={stores['next']}", "size=31", f"out={out}", "progress=false",
                 "overwrite=true"]) == 0
    assert EpisodeStore.open(out).num_steps == 31


@pytest.mark.parametrize("args, message", [
    ([], "usage: dmzoo synthesize"),
    (["dataset=x", "size=3", "out=y"], "missing required option(s) ['model']"),
    (["model=m", "dataset=x", "size=3", "out=y", "szie=4"], "unknown option(s) ['szie']"),
    (["model=m", "dataset=x", "size=many", "out=y"], "size='many': expected an integer"),
    (["model=/no/such/model", "dataset=x", "size=3", "out=y"], "does not exist"),
])
def test_command_errors(args: list[str], message: str, capsys: pytest.CaptureFixture) -> None:
    assert main(args) == 2
    captured = capsys.readouterr()
    assert message in captured.err + captured.out


def test_command_errors_with_a_model(stores: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    synth = save_export(tiny_synther(stores["next"]), tmp_path / "synth")
    bc = save_export(build_algorithm("bc", {"obs_dim": OBS, "action_dim": ACT}), tmp_path / "bc")
    base = [f"dataset={stores['next']}", f"out={tmp_path / 'o.zarr'}", "progress=false"]
    cases = [
        ([f"model={bc}", "size=5", *base], "not a data synthesizer"),
        ([f"model={synth}", "size=5", "mix=both", *base], "mix must be one of"),
        ([f"model={synth}", "size=0", *base], "size must be a positive int"),
        ([f"model={synth}", "size=5", "mix=augmented", *base], "must exceed the source's 72 transitions"),
        ([f"model={synth}", "size=5", f"dataset={tmp_path / 'none.zarr'}", f"out={tmp_path / 'o.zarr'}"],
         "does not exist"),
        ([f"model={synth}", "size=5", f"out={stores['next']}", f"dataset={stores['next']}"], "the source store itself"),
    ]
    for args, message in cases:
        assert main(args) == 2, args
        assert message in capsys.readouterr().err, args
    assert not (tmp_path / "o.zarr").exists()


def test_wrong_shapes_and_keys_are_refused(stores: dict[str, Path], tmp_path: Path) -> None:
    wide = build_algorithm("synther", {"obs_dim": OBS + 1, "action_dim": ACT, "network_params": TINY_NET})
    with pytest.raises(ValueError, match="trained on 4 numbers per step"):
        upsample_dataset(wide, stores["next"], tmp_path / "w.zarr", 5)
    path = tmp_path / "info.zarr"
    with EpisodeStore.create(path) as store:
        store.append_episode({"obs": np.zeros((4, OBS), np.float32), "action": np.zeros((4, ACT), np.float32),
                              "reward": np.zeros(4, np.float32), "info/goal": np.zeros((4, 2), np.float32)})
    module = tiny_synther(stores["next"])
    with pytest.raises(ValueError, match=r"drop_keys=\['info/goal'\]"):
        upsample_dataset(module, path, tmp_path / "i.zarr", 5)
    out = upsample_dataset(module, path, tmp_path / "i.zarr", 5, drop_keys=["info/goal"])
    assert EpisodeStore.open(out).keys == ["action", "next_obs", "obs", "reward"]


def test_edm_family_trains_and_samples(stores: dict[str, Path]) -> None:
    module = tiny_synther(stores["next"], diffusion={"family": "edm"}, sampling={"steps": 3})
    assert module.sampling_defaults["solver"] == "heun"
    batch = TransitionDataModule(stores["next"], batch_size=16)
    batch.setup("fit")
    loss = module.compute_loss(batch.train_dataset.__getitems__(np.arange(16)))
    assert torch.isfinite(loss)
    out = module.synthesize(5, generator=torch.Generator().manual_seed(0))
    assert out["obs"].shape == (5, OBS) and np.all(np.isfinite(out["next_obs"]))
    with pytest.raises(ValueError, match="unknown diffusion \\(edm\\) option"):
        tiny_synther(stores["next"], diffusion={"family": "edm", "schedule": "linear"})
    with pytest.raises(ValueError, match="diffusion.family must be"):
        tiny_synther(stores["next"], diffusion={"family": "flow"})


def test_bare_out_name_goes_into_the_dataset_root(stores: dict[str, Path], tmp_path: Path,
                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    from dmzoo.algos.synthesize import output_path

    monkeypatch.setenv("DMZOO_DATA_DIR", str(tmp_path))
    assert output_path("hopper_synth") == tmp_path / "hopper_synth.zarr"
    assert output_path(tmp_path / "x.zarr") == tmp_path / "x.zarr"
    upsample_dataset(tiny_synther(stores["next"]), stores["next"], "toy_synth", 12)
    # the new store trains by name, like any generated dataset
    dm = TransitionDataModule("toy_synth", batch_size=4)
    dm.setup("fit")
    assert len(dm.train_dataset) == 12
