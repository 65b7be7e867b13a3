"""AdaptDiffuser: the discriminator and filter, the synthetic store of a round, and the rounds end to end."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from dmzoo.algos import load_export
from dmzoo.algos.adapt_diffuser import AdaptDiffuser
from dmzoo.algos.adapt_rounds import (
    MergedTrajectoryDataModule,
    MixedSegments,
    calibrate_thresholds,
    filter_trajectories,
    generate,
    load_round_config,
    round_config,
    run_rounds,
    write_synthetic_store,
)
from dmzoo.data import TrajectoryDataModule
from dmzoo.data.store import EpisodeStore

TINY_NET = {"network_params": {"model_dim": 8, "emb_dim": 8, "dim_mult": [1, 2], "kernel_size": 3},
            "value": {"name": "HalfJannerUNet1d", "params": {"model_dim": 8, "emb_dim": 8, "dim_mult": [1, 2],
                                                               "kernel_size": 3}},
            "discriminator": {"hidden_dim": 16, "n_layers": 1}, "diffusion": {"discrete_steps": 5}}
CONCAT = {"obs": ["obs", "info/goal"]}


def write_maze_like_store(path: Path, episodes: int = 6, length: int = 24, seed: int = 0) -> Path:
    """PointMaze's store layout: obs (x, y, vx, vy), info/goal, info/success, reward, terminal, truncated."""
    rng = np.random.default_rng(seed)
    with EpisodeStore.create(path, attrs={"source": "unit"}) as store:
        for _ in range(episodes):
            goal = np.repeat(rng.uniform(-1, 1, (1, 2)), length, 0).astype(np.float32)
            pos = np.cumsum(rng.normal(0, 0.05, (length, 2)), 0).astype(np.float32)
            vel = np.diff(pos, axis=0, prepend=pos[:1]).astype(np.float32)
            success = np.linalg.norm(pos - goal, axis=1) < 0.5
            trunc = np.zeros(length, dtype=bool)
            trunc[-1] = True
            store.append_episode({"obs": np.concatenate([pos, vel], 1), "action": rng.uniform(-1, 1, (length, 2)).astype(np.float32),
                                  "reward": success.astype(np.float32), "terminal": np.zeros(length, dtype=bool),
                                  "truncated": trunc, "info/goal": goal, "info/success": success})
    return path


@pytest.fixture(scope="module")
def maze_store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_maze_like_store(tmp_path_factory.mktemp("adapt") / "maze.zarr")


def tiny_module() -> AdaptDiffuser:
    torch.manual_seed(0)
    return AdaptDiffuser(6, 2, horizon=8, goal_dims=[4, 5], position_dims=[0, 1], **TINY_NET,
                         sampling={"candidates": 2, "steps": 3})


def test_filter_keeps_exactly_the_trajectories_that_pass() -> None:
    err = np.array([0.1, 0.5, 0.2, 0.9, 0.2, 0.3])
    value = np.array([5.0, 9.0, 1.0, 7.0, 3.0, 3.0])
    keep = filter_trajectories(err, value, max_dynamics_error=0.3, min_return=3.0)
    # by hand: row 0 passes both; 1 fails dynamics; 2 fails return; 3 fails dynamics; 4, 5 sit on the bounds
    np.testing.assert_array_equal(keep, [True, False, False, False, True, True])
    with pytest.raises(ValueError, match="1-d"):
        filter_trajectories(err, value[:3], 0.3, 3.0)


def test_dynamics_error_measures_the_worst_step_off_the_goal_columns() -> None:
    module = tiny_module().eval()
    last = module.dynamics[-1]
    torch.nn.init.zeros_(last.weight)
    torch.nn.init.zeros_(last.bias)  # f(s, a) = 0: every plan should stand still
    plans = torch.zeros(3, 8, module.row_dim)
    plans[1, 5:, 0] = 0.4           # one jump of 0.4 in one of the four dynamic columns
    plans[2, :, 4] = torch.linspace(-1, 1, 8)  # moving goal columns are not dynamics
    err = module.dynamics_error(plans)
    torch.testing.assert_close(err, torch.tensor([0.0, 0.4 / 2.0, 0.0]))  # RMS over 4 columns: 0.4 / sqrt(4)
    keep = filter_trajectories(err.numpy(), np.zeros(3), max_dynamics_error=0.1, min_return=0.0)
    np.testing.assert_array_equal(keep, [True, False, True])


def test_round_store_has_the_source_keys(maze_store: Path, tmp_path: Path) -> None:
    dm = TrajectoryDataModule(maze_store, horizon=8, padding="none", keys=["obs", "action", "reward"],
                              concat_keys=CONCAT, batch_size=16)
    dm.setup("fit")
    module = tiny_module()
    module.fit_normalizers(dm)
    module.eval()
    gen = generate(module, dm.train_dataset, 10, 4, {}, torch.Generator().manual_seed(0), np.random.default_rng(0))
    accepted = np.arange(10) % 3 != 0  # 6 of 10
    path = write_synthetic_store(tmp_path / "round1.zarr", dm, gen, accepted, card={"round": 1})
    source, synth = EpisodeStore.open(maze_store), EpisodeStore.open(path)
    assert synth.keys == source.keys
    assert synth.shapes() == source.shapes()
    assert synth.num_episodes == 6 and synth.num_steps == 6 * 8
    data = synth.load_memory()
    states = gen["states"][accepted].reshape(-1, 6)
    np.testing.assert_allclose(data["obs"], states[:, :4], rtol=0, atol=1e-6)
    np.testing.assert_allclose(data["info/goal"], states[:, 4:], rtol=0, atol=1e-6)
    np.testing.assert_allclose(data["action"], gen["actions"][accepted].reshape(-1, 2), rtol=0, atol=1e-6)
    assert data["truncated"].reshape(6, 8)[:, -1].all() and not data["terminal"].any()
    assert synth.card["context_keys_copied_from_source"] == ["info/success"]
    assert write_synthetic_store(tmp_path / "none.zarr", dm, gen, np.zeros(10, bool), card={}) is None
    # the merged DataModule trains on the source's training episodes plus every synthetic episode
    merged = MergedTrajectoryDataModule(maze_store, [path], horizon=8, padding="none",
                                        keys=["obs", "action", "reward"], concat_keys=CONCAT, batch_size=16)
    merged.setup("fit")
    assert merged.data.num_episodes == source.num_episodes + 6
    assert len(merged.train_dataset) == len(dm.train_dataset) + 6  # one 8-step window per synthetic episode
    # with a synthetic fraction the synthetic windows are drawn at that rate
    mixed = MergedTrajectoryDataModule(maze_store, [path], synthetic_fraction=0.25, horizon=8, padding="none",
                                       keys=["obs", "action", "reward"], concat_keys=CONCAT, batch_size=16)
    mixed.setup("fit")
    ds = mixed.train_dataset
    assert isinstance(ds, MixedSegments) and ds.n_real == len(dm.train_dataset)
    assert ds.n_synthetic == round(ds.n_real / 3)  # 0.25 / 0.75 of the real windows
    batch = ds.__getitems__(np.arange(len(ds)))
    synth_obs = data["obs"].reshape(6, 8, 4)
    is_synth = np.array([any(np.array_equal(o[:, :4], e) for e in synth_obs) for o in batch["obs"]])
    assert is_synth.sum() == ds.n_synthetic


def test_thresholds_from_the_generated_plans() -> None:
    gen = {"dynamics_error": np.arange(11, dtype=float), "value": np.arange(11, dtype=float) * 2}
    cfg = {"max_dynamics_error": None, "min_return": None, "dynamics_quantile": 0.3, "return_quantile": 0.8,
           "reference": "generated"}
    max_err, min_ret = calibrate_thresholds(None, None, cfg, np.random.default_rng(0), gen)
    assert (max_err, min_ret) == (3.0, 16.0)  # quantiles of 0..10 and 0..20
    keep = filter_trajectories(gen["dynamics_error"], gen["value"][::-1], max_err, min_ret)
    np.testing.assert_array_equal(np.nonzero(keep)[0], [0, 1, 2])  # low error and value 20, 18, 16
    assert calibrate_thresholds(None, None, {**cfg, "max_dynamics_error": 0.5}, np.random.default_rng(0), gen)[0] == 0.5


def test_round_config_rejects_unknown_keys() -> None:
    with pytest.raises(ValueError, match="unknown rounds config"):
        round_config({"roundz": 2})
    with pytest.raises(ValueError, match="unknown filter"):
        round_config({"filter": {"max_error": 1.0}})
    with pytest.raises(ValueError, match="return_quantile"):
        round_config({"filter": {"return_quantile": 1.5}})
    with pytest.raises(ValueError, match="reference"):
        round_config({"filter": {"reference": "both"}})


def test_a_round_runs_end_to_end(maze_store: Path, tmp_path: Path) -> None:
    cfg_file = tmp_path / "rounds.yaml"
    cfg_file.write_text(json.dumps({
        "train": ["algo=adapt_diffuser", "task=pointmaze_umaze", f"task.dataset={maze_store}",
                  "algo.datamodule_params.horizon=8", "algo.datamodule_params.padding=none", "algo.batch_size=16",
                  "algo.params.goal_dims=[4,5]", "algo.params.position_dims=[0,1]",
                  "net.params.model_dim=8", "net.params.emb_dim=8", "net.params.dim_mult=[1,2]",
                  "algo.params.value.params.model_dim=8", "algo.params.value.params.emb_dim=8",
                  "algo.params.value.params.dim_mult=[1,2]", "algo.params.discriminator.hidden_dim=16",
                  "diffusion.discrete_steps=5", "trainer.max_steps=4", "callbacks.rollout=null",
                  "callbacks.checkpoint.every_n_train_steps=100", "logger.tensorboard=false",
                  "trainer.enable_progress_bar=false", "trainer.enable_model_summary=false", "torch_threads=1"],
        "out_dir": str(tmp_path / "out"), "samples": 8, "plan_batch": 4,
        "sampling": {"candidates": 2, "steps": 3},
        "filter": {"max_dynamics_error": 1.0e9, "min_return": -1.0e9},
        "finetune": {"steps": 3, "lr": 1.0e-4}}))
    summaries = run_rounds(load_round_config(cfg_file, ["rounds=1"]))
    assert [s["round"] for s in summaries] == [1]
    s = summaries[0]
    assert s["generated"] == 8 and s["accepted"] == 8 and s["acceptance_rate"] == 1.0
    assert json.loads((tmp_path / "out" / "rounds.json").read_text()) == summaries
    synth = EpisodeStore.open(s["store"])
    assert synth.keys == EpisodeStore.open(maze_store).keys and synth.num_episodes == 8
    loaded = load_export(s["export"])
    assert isinstance(loaded, AdaptDiffuser) and int(loaded.updates) == 4 + 3
    # fine-tuning moved the diffusion model only: the value head and the discriminator are round 0's
    before = load_export(tmp_path / "out" / "round0" / "export")
    for name in ("value_fn", "dynamics", "reward_model"):
        for a, b in zip(getattr(before, name).parameters(), getattr(loaded, name).parameters()):
            assert torch.equal(a, b)
    assert any(not torch.equal(a, b) for a, b in zip(before.model.parameters(), loaded.model.parameters()))
