"""DataModules: episode split, seeding, workers with an on-disk image key, a real Trainer.fit."""

from __future__ import annotations

import lightning as L
import numpy as np
import pytest
import torch
from torch import nn

from dmzoo.data.datamodule import (SequenceDataModule, TrajectoryDataModule, TransitionDataModule, split_episodes)
from dmzoo.data.store import EpisodeStore

from data_helpers import make_episode


@pytest.fixture(scope="module")
def store_path(tmp_path_factory):
    path = tmp_path_factory.mktemp("dm") / "toy.zarr"
    rng = np.random.default_rng(0)
    with EpisodeStore.create(path, attrs={"source": "unit"}) as st:
        for i in range(12):
            ep = make_episode(20 + i, offset=100.0 * i, terminal=i % 3 == 0)
            ep["img"] = rng.integers(0, 255, (20 + i, 8, 8, 3), dtype=np.uint8)
            st.append_episode(ep)
    return path


def test_split_is_by_episode_seeded_and_disjoint():
    tr, va = split_episodes(10, 0.2, seed=3)
    assert len(va) == 2 and len(tr) == 8 and not set(tr) & set(va)
    tr2, va2 = split_episodes(10, 0.2, seed=3)
    assert np.array_equal(va, va2)
    assert not np.array_equal(split_episodes(10, 0.5, seed=4)[1], split_episodes(10, 0.5, seed=5)[1])
    assert len(split_episodes(10, 0.01, seed=0)[1]) == 1  # asked for validation: at least one episode
    with pytest.raises(ValueError, match="val_fraction"):
        split_episodes(10, 1.0, seed=0)


def test_sequence_module_batches_stay_in_their_split(store_path):
    dm = SequenceDataModule(store_path, horizon=8, obs_horizon=2, action_horizon=4, batch_size=16,
                            val_fraction=0.25, seed=1)
    dm.setup("fit")
    train_eps = set(dm.train_episodes.tolist())
    for loader, eps in ((dm.train_dataloader(), train_eps), (dm.val_dataloader(), set(dm.val_episodes.tolist()))):
        for batch in loader:
            episode_of = (batch["obs"][:, 0, 0] // 100).long().unique().tolist()
            assert set(episode_of) <= eps
    first = next(iter(dm.train_dataloader()))["obs"]
    again = SequenceDataModule(store_path, horizon=8, obs_horizon=2, action_horizon=4, batch_size=16,
                               val_fraction=0.25, seed=1)
    torch.testing.assert_close(next(iter(again.train_dataloader()))["obs"], first)


def test_workers_read_lazy_image_key(store_path):
    dm = SequenceDataModule(store_path, horizon=4, obs_horizon=2, action_horizon=2, batch_size=8,
                            obs_keys=("obs", "img"), lazy_keys=("img",), num_workers=2, seed=0)
    dm.setup("fit")
    eager = SequenceDataModule(store_path, horizon=4, obs_horizon=2, action_horizon=2, batch_size=8,
                               obs_keys=("obs", "img"), seed=0)
    got = next(iter(dm.train_dataloader()))
    want = next(iter(eager.train_dataloader()))
    assert got["img"].dtype == torch.uint8 and got["img"].shape == (8, 2, 8, 8, 3)
    torch.testing.assert_close(got["img"], want["img"])


def test_by_name_and_missing_keys(store_path, monkeypatch):
    monkeypatch.setenv("DMZOO_DATA_DIR", str(store_path.parent))
    dm = TransitionDataModule("toy", batch_size=4)
    dm.setup()
    assert dm.path == store_path
    with pytest.raises(FileNotFoundError, match="nope"):
        TransitionDataModule("nope")
    bad = SequenceDataModule(store_path, key_map={"obs": "state"})
    with pytest.raises(KeyError, match="state"):
        bad.setup()


def test_trajectory_and_normalizer_use_training_rows(store_path):
    dm = TrajectoryDataModule(store_path, horizon=8, batch_size=8, val_fraction=0.25, seed=2)
    dm.setup()
    norm = dm.normalizer("obs", "minmax")
    rows = dm.training_rows("obs")
    ep_of_rows = np.unique(rows[:, 0] // 100).astype(int)
    assert set(ep_of_rows.tolist()) == set(dm.train_episodes.tolist())
    z = norm.normalize(torch.from_numpy(rows))
    assert float(z.min()) == pytest.approx(-1.0) and float(z.max()) == pytest.approx(1.0)
    batch = next(iter(dm.train_dataloader()))
    assert set(batch) >= {"obs", "action", "value", "rtg", "episode_return", "mask"}


class _TinyRegressor(L.LightningModule):
    """Predicts the action window from the observation history: enough to exercise fit."""

    def __init__(self, obs_dim: int, act_dim: int, to: int, h: int) -> None:
        super().__init__()
        self.net = nn.Linear(obs_dim * to, act_dim * h)
        self.seen = 0

    def training_step(self, batch, batch_idx):
        x = batch["obs"].flatten(1)
        loss = nn.functional.mse_loss(self.net(x), batch["action"].flatten(1))
        self.seen += x.shape[0]
        return loss

    def validation_step(self, batch, batch_idx):
        self.log("val_loss", nn.functional.mse_loss(self.net(batch["obs"].flatten(1)), batch["action"].flatten(1)))

    def configure_optimizers(self):
        return torch.optim.Adam(self.parameters(), lr=1e-3)


def test_datamodule_feeds_trainer_fit(store_path):
    dm = SequenceDataModule(store_path, horizon=8, obs_horizon=2, action_horizon=4, batch_size=16,
                            val_fraction=0.2, seed=0)
    model = _TinyRegressor(3, 2, 2, 8)
    before = model.net.weight.detach().clone()
    trainer = L.Trainer(max_steps=5, accelerator="cpu", logger=False, enable_checkpointing=False,
                        enable_progress_bar=False, enable_model_summary=False, limit_val_batches=2,
                        val_check_interval=5, check_val_every_n_epoch=None)
    trainer.fit(model, datamodule=dm)
    assert trainer.global_step == 5 and model.seen == 5 * 16
    assert not torch.equal(before, model.net.weight)
    assert "val_loss" in trainer.callback_metrics


def test_diffusion_policy_pusht_zarr_with_key_map_and_concat(tmp_path):
    """A diffusion_policy ReplayBuffer (zarr v2) feeds the policy module directly, no import step."""
    import numcodecs
    import zarr

    rng = np.random.default_rng(0)
    lengths = [30, 25, 40]
    n = sum(lengths)
    state = rng.uniform(0, 512, (n, 5)).astype(np.float32)
    keypoint = rng.uniform(0, 512, (n, 9, 2)).astype(np.float32)
    img = rng.integers(0, 255, (n, 12, 12, 3), dtype=np.uint8)
    g = zarr.open_group(tmp_path / "pusht_replay.zarr", mode="w", zarr_format=2)
    comp = numcodecs.Blosc(cname="lz4")
    for k, v in {"state": state, "keypoint": keypoint, "img": img,
                 "action": rng.uniform(0, 512, (n, 2)).astype(np.float32)}.items():
        g.create_array(f"data/{k}", data=v, chunks=(16,) + v.shape[1:], compressors=comp)
    g.create_array("meta/episode_ends", data=np.cumsum(lengths), compressors=comp)

    dm = SequenceDataModule(tmp_path / "pusht_replay.zarr", horizon=16, obs_horizon=2, action_horizon=8,
                            obs_keys=("obs", "image"), key_map={"image": "img"}, lazy_keys=("img",),
                            concat_keys={"obs": ["keypoint", "state[:2]"]}, batch_size=8)
    dm.setup()
    ds = dm.train_dataset
    batch = ds.__getitems__(np.arange(len(ds)))
    assert batch["obs"].shape == (len(ds), 2, 20) and batch["image"].shape == (len(ds), 2, 12, 12, 3)
    # window 1 of episode 0 starts at row 0: obs rows (0, 1) = 18 keypoint coords + agent (x, y)
    np.testing.assert_array_equal(batch["obs"][1, 0], np.r_[keypoint[0].reshape(-1), state[0, :2]])
    np.testing.assert_array_equal(batch["image"][1], img[[0, 1]])
    assert dm.dims()["obs"] == (20,)
    with pytest.raises(ValueError, match="key spec"):
        SequenceDataModule(tmp_path / "pusht_replay.zarr", concat_keys={"obs": ["state[0]"]})


def test_transition_validation_uses_training_reward_scale(store_path):
    dm = TransitionDataModule(store_path, reward_normalization="returns_range", val_fraction=0.25, seed=0)
    dm.setup()
    assert dm.val_dataset.reward_stats == dm.train_dataset.reward_stats
    rewards = dm.data.arrays["reward"].astype(np.float64)
    starts = np.r_[0, dm.data.episode_ends[:-1]]
    returns = np.add.reduceat(rewards, starts)[dm.train_episodes]
    scale = 1000.0 / (returns.max() - returns.min())
    val_rows = dm.val_dataset.index
    np.testing.assert_allclose(dm.val_dataset.reward[val_rows], rewards[val_rows] * scale, rtol=1e-5)
