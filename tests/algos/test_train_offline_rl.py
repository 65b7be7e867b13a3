"""Offline-RL algorithms through the generic ``dmzoo train`` path: presets compose, runs count batches."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from dmzoo.algos.export import load_export
from dmzoo.data.store import EpisodeStore
from dmzoo.train import build_module, compose_config, main, optimizer_steps_per_batch, train

CPU_PRESETS = ["bc_hopper_medium_cpu", "bc_hopper_medium_replay_cpu", "dql_hopper_medium_cpu",
               "dql_hopper_medium_replay_cpu", "edp_hopper_medium_cpu", "idql_hopper_medium_cpu",
               "idql_hopper_medium_replay_cpu"]
PAPER_PRESETS = ["bc_hopper_medium", "dql_hopper_medium", "edp_hopper_medium", "idql_hopper_medium"]
TINY = ["callbacks.rollout=null", "logger.tensorboard=false", "trainer.enable_progress_bar=false",
        "trainer.enable_model_summary=false", "trainer.log_every_n_steps=1", "torch_threads=1",
        "algo.batch_size=32", "callbacks.checkpoint.every_n_train_steps=2"]


def _plain(overrides: list[str]) -> dict:
    from omegaconf import OmegaConf

    return OmegaConf.to_container(compose_config(overrides), resolve=True)


@pytest.fixture(scope="module")
def hopper_store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Six random 30-step episodes with Hopper's shapes (11-d state, 3-d action in [-1, 1])."""
    rng = np.random.default_rng(0)
    path = tmp_path_factory.mktemp("data") / "hopper_tiny.zarr"
    with EpisodeStore.create(path, attrs={"source": "unit"}) as store:
        for i in range(6):
            n = 30
            obs = rng.normal(size=(n + 1, 11)).astype(np.float32)
            terminal = np.zeros(n, bool)
            terminal[-1] = i % 2 == 0
            store.append_episode({"obs": obs[:-1], "next_obs": obs[1:], "action": rng.uniform(-1, 1, (n, 3)).astype(
                np.float32), "reward": rng.normal(size=n).astype(np.float32), "terminal": terminal,
                "truncated": ~terminal & (np.arange(n) == n - 1)})
    return path


@pytest.mark.parametrize("preset", CPU_PRESETS + PAPER_PRESETS)
def test_every_preset_composes_and_builds(preset: str) -> None:
    cfg = _plain([f"experiment={preset}"])
    assert cfg["task"]["name"] == "hopper" and cfg["algo"]["datamodule"] == "transition"
    assert cfg["callbacks"]["rollout"]["episodes"] == 30 and cfg["algo"]["batch_size"] == 256
    module = build_module(cfg)
    assert module.config_params()["obs_dim"] == 11 and module.config_params()["action_dim"] == 3
    assert module.optimizer_params["lr"] == 3.0e-4
    assert module.optimizer_params["total_steps"] == cfg["trainer"]["max_steps"]


def test_groups_fill_network_and_diffusion() -> None:
    cfg = _plain(["experiment=idql_hopper_medium_cpu", "net.params.hidden_dim=32", "algo.params.iql_tau=0.8"])
    module = build_module(cfg)
    params = module.config_params()
    assert params["network"] == "LNResnet" and params["network_params"]["hidden_dim"] == 32
    assert params["diffusion"]["discrete_steps"] is None and params["iql_tau"] == 0.8
    assert cfg["callbacks"]["rollout"]["sampling"] == {"candidates": 16}
    edp = build_module(_plain(["algo=edp", "task=hopper_medium"]))
    assert edp.config_params()["network"] == "DQL_MLP" and edp.config_params()["diffusion"]["discrete_steps"] == 1000


def test_dql_run_counts_batches_and_exports(hopper_store: Path, tmp_path: Path) -> None:
    cfg = compose_config(["experiment=dql_hopper_medium_cpu", *TINY, f"task.dataset={hopper_store}",
                          "trainer.max_steps=4", "net.params.hidden_dim=16", "algo.params.critic.hidden_dim=16",
                          f"run_dir={tmp_path / 'run'}"])
    result = train(cfg)
    assert optimizer_steps_per_batch(result.module) == 2
    assert int(result.module.updates) == 4 and result.metrics["global_step"] == 8
    assert result.metrics["gradient_steps"] == 4
    assert (result.run_dir / "checkpoints" / "last.ckpt").is_file()
    loaded = load_export(result.export_dir)
    obs = torch.randn(5, 11)
    a = result.module.act(obs, generator=torch.Generator().manual_seed(3))
    b = loaded.act(obs, generator=torch.Generator().manual_seed(3))
    assert torch.equal(a, b)


def test_unknown_sampling_option_is_one_line(hopper_store: Path, tmp_path: Path, capsys) -> None:
    rc = main(["algo=dql", "task=hopper_medium", f"task.dataset={hopper_store}", "+algo.params.sampling.candidatez=3",
               f"run_dir={tmp_path / 'r'}", *TINY])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "candidatez" in err and len(err.splitlines()) == 1
