"""Fixtures of the algorithm tests: a tiny PushT-shaped store and tiny-width training overrides."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dmzoo.data.store import EpisodeStore

# 10 episodes of 40 steps: 37 windows each (horizon 8, To 2, Ta 4), so 3 batches of 100 per epoch
EPISODES, LENGTH, BATCHES_PER_EPOCH = 10, 40, 3

# Tiny networks, no rollouts, no periodic checkpoints: a few seconds per run on 2 cores.
TINY = [
    "net=chi_unet1d", "net.params.model_dim=8", "net.params.emb_dim=8", "net.params.dim_mult=[1,2]",
    "algo.horizon=8", "algo.obs_steps=2", "algo.action_steps=4", "algo.batch_size=100",
    "algo.optimizer.warmup_steps=2", "diffusion.discrete_steps=20", "callbacks.rollout=null",
    "callbacks.checkpoint.every_n_train_steps=3", "logger.tensorboard=false", "trainer.log_every_n_steps=1",
    "trainer.enable_progress_bar=false", "trainer.enable_model_summary=false", "torch_threads=1",
]


def write_pusht_like_store(path: Path, episodes: int = EPISODES, length: int = LENGTH, seed: int = 0) -> Path:
    """Random-walk episodes with PushT's shapes: 5-dim state observations, 2-dim pixel-target actions."""
    rng = np.random.default_rng(seed)
    with EpisodeStore.create(path, attrs={"source": "unit"}) as store:
        for _ in range(episodes):
            obs = np.clip(256 + np.cumsum(rng.normal(0, 8, (length, 5)), axis=0), 0, 512).astype(np.float32)
            action = np.clip(obs[:, :2] + rng.normal(0, 4, (length, 2)), 0, 512).astype(np.float32)
            trunc = np.zeros(length, dtype=bool)
            trunc[-1] = True
            store.append_episode({"obs": obs, "action": action, "reward": np.zeros(length, np.float32),
                                  "terminal": np.zeros(length, dtype=bool), "truncated": trunc})
    return path


@pytest.fixture(scope="session")
def pusht_store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_pusht_like_store(tmp_path_factory.mktemp("data") / "pusht_state.zarr")


@pytest.fixture()
def tiny_overrides(pusht_store: Path, tmp_path: Path) -> list[str]:
    return [*TINY, f"task.dataset={pusht_store}", f"run_dir={tmp_path / 'run'}"]
