"""The training API and CLI end to end on a tiny store: run folders, export, resume, DDP, config errors."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from dmzoo.algos import load_export
from dmzoo.train import compose_config, main, train

BATCHES_PER_EPOCH = 3  # the tiny store of conftest.py: 370 windows, batches of 100, drop_last

ROOT = Path(__file__).resolve().parents[2]


def test_python_api_writes_a_complete_run_folder(tiny_overrides) -> None:
    result = train(compose_config([*tiny_overrides, "trainer.max_steps=6"]))
    run = result.run_dir
    assert (run / "config.yaml").is_file() and (run / "metrics.json").is_file()
    assert (run / "checkpoints" / "last.ckpt").is_file()
    assert list((run / "csv").glob("version_*/metrics.csv"))
    assert result.metrics["global_step"] == 6
    loaded = load_export(result.export_dir)
    # the export holds the EMA weights, which the returned module carries too
    for key, value in loaded.state_dict().items():
        assert torch.equal(value, result.module.state_dict()[key]), key
    obs = np.full((2, 2, 5), 256.0)
    assert loaded.act(obs, solver="ddim", steps=2).shape == (2, 4, 2)


def test_resume_gives_the_same_ema_weights_as_a_straight_run(tiny_overrides, tmp_path) -> None:
    # stop at an epoch boundary: the loader has no mid-epoch state, so that is where a resume is exact
    n = BATCHES_PER_EPOCH
    straight = train(compose_config([*tiny_overrides, f"trainer.max_steps={2 * n}"]), run_dir=tmp_path / "straight")
    half = [*tiny_overrides, f"trainer.max_steps={n}", f"algo.optimizer.total_steps={2 * n}"]
    train(compose_config(half), run_dir=tmp_path / "split")
    resumed = train(compose_config([*tiny_overrides, f"trainer.max_steps={2 * n}"]), run_dir=tmp_path / "split",
                    resume="last")
    assert resumed.metrics["global_step"] == 2 * n
    a = load_file(str(straight.export_dir / "model.safetensors"))
    b = load_file(str(resumed.export_dir / "model.safetensors"))
    assert a.keys() == b.keys()
    for key in a:
        assert torch.equal(a[key], b[key]), key


def test_config_errors_exit_with_one_line(tiny_overrides, capsys) -> None:
    assert main(["algo=nope"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error:") and "algo/nope" in err and "\n" not in err
    assert main([*tiny_overrides, "algo.horizon=6", "net.params.dim_mult=[1,2,4]"]) == 2
    err = capsys.readouterr().err.strip()
    assert "divisible by 4" in err and "\n" not in err
    assert main([*tiny_overrides, "trainer.no_such_option=1"]) == 2
    assert "\n" not in capsys.readouterr().err.strip()


def _env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}


def test_cli_subprocess_trains_and_evaluates(tiny_overrides, tmp_path) -> None:
    run = tmp_path / "cli"
    overrides = [o for o in tiny_overrides if not o.startswith(("run_dir=", "callbacks.rollout="))]
    rollout = ["callbacks.rollout.episodes=2", "callbacks.rollout.num_envs=2", "callbacks.rollout.max_episode_steps=16"]
    proc = subprocess.run([sys.executable, "-m", "dmzoo.cli", "train", *overrides, *rollout, "trainer.max_steps=20",
                           f"run_dir={run}"], capture_output=True, text=True, env=_env(), timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert (run / "export" / "model.safetensors").is_file()
    assert "eval/score" in (run / "metrics.json").read_text()
    proc = subprocess.run([sys.executable, "-m", "dmzoo.cli", "eval", f"model={run}", "solver=ddim", "steps=3",
                           "episodes=2", "num_envs=2", "max_episode_steps=16", "progress=false"],
                          capture_output=True, text=True, env=_env(), timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "score" in proc.stdout and "'solver': 'ddim'" in proc.stdout


def test_ddp_two_cpu_processes_keep_identical_weights(tiny_overrides, tmp_path) -> None:
    out = tmp_path / "ddp"
    overrides = [o for o in tiny_overrides if not o.startswith("run_dir=")]
    proc = subprocess.run([sys.executable, str(Path(__file__).with_name("ddp_worker.py")), str(out), *overrides,
                           "trainer=ddp", "trainer.accelerator=cpu", "trainer.devices=2", "trainer.max_steps=3",
                           "trainer.enable_progress_bar=false", f"run_dir={out / 'run'}"],
                          capture_output=True, text=True, env=_env(), timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    ranks = [torch.load(out / f"rank{r}.pt") for r in (0, 1)]
    assert ranks[0]["world_size"] == ranks[1]["world_size"] == 2
    for key in ranks[0]["state"]:
        assert torch.equal(ranks[0]["state"][key], ranks[1]["state"][key]), key
    # 3 steps moved the weights away from the initialisation (the test would pass vacuously otherwise)
    assert any(not torch.equal(ranks[0]["state"][k], ranks[0]["init"][k]) for k in ranks[0]["init"])


def test_bf16_mixed_precision_is_selectable(tiny_overrides) -> None:
    result = train(compose_config([*tiny_overrides, "trainer.max_steps=3", "trainer.precision=bf16-mixed"]))
    assert result.metrics["global_step"] == 3 and np.isfinite(result.metrics["train/loss"])
    weights = load_file(str(result.export_dir / "model.safetensors"))
    assert all(v.dtype == torch.float32 for v in weights.values())  # autocast computes in bf16, weights stay fp32


def test_multirun_sweep_trains_one_folder_per_job(tiny_overrides, tmp_path) -> None:
    overrides = [o for o in tiny_overrides if not o.startswith("run_dir=")]
    proc = subprocess.run([sys.executable, "-m", "dmzoo.cli", "train", "-m", *overrides, "trainer.max_steps=2",
                           "seed=0,1", f"hydra.sweep.dir={tmp_path / 'sweep'}"],
                          capture_output=True, text=True, env=_env(), timeout=300, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]
    for job in ("0", "1"):
        assert (tmp_path / "sweep" / job / "export" / "model.safetensors").is_file()
    seeds = [(tmp_path / "sweep" / job / "config.yaml").read_text() for job in ("0", "1")]
    assert "seed: 0" in seeds[0] and "seed: 1" in seeds[1]


def test_image_task_trains_through_the_cli(tmp_path) -> None:
    from dmzoo.data.store import EpisodeStore

    rng = np.random.default_rng(0)
    store = tmp_path / "pusht_image.zarr"
    with EpisodeStore.create(store, attrs={"source": "unit"}) as s:
        for _ in range(4):
            n = 20
            state = rng.uniform(0, 512, (n, 5)).astype(np.float32)
            s.append_episode({"img": rng.integers(0, 256, (n, 16, 16, 3), dtype=np.uint8), "state": state,
                              "action": state[:, :2] + rng.normal(0, 4, (n, 2)).astype(np.float32),
                              "reward": np.zeros(n, np.float32), "terminal": np.zeros(n, bool),
                              "truncated": np.arange(n) == n - 1})
    cfg = compose_config([
        "experiment=dp_pusht_image_cpu", f"task.dataset={store}", "trainer.max_steps=2", "algo.batch_size=8",
        "algo.horizon=8", "algo.action_steps=4", "algo.optimizer.warmup_steps=1", "net.params.model_dim=8",
        "net.params.emb_dim=8", "net.params.dim_mult=[1,2]", "diffusion.discrete_steps=10",
        "algo.obs_encoder={embed_dim: 16, feature_dim: 8, crop_shape: [12, 12], widths: [4, 8], blocks: [1, 1], "
        "num_keypoints: 4}", "callbacks.rollout=null", "logger.tensorboard=false", "trainer.enable_progress_bar=false",
        "trainer.enable_model_summary=false", "torch_threads=1", f"run_dir={tmp_path / 'run'}"])
    result = train(cfg)
    assert result.metrics["global_step"] == 2
    loaded = load_export(result.export_dir)
    assert loaded.obs_type == "image" and loaded.obs_dim == 2
    # the environment's layout: (B, To, 3, H, W) frames and the agent position
    obs = {"image": rng.integers(0, 256, (3, 2, 3, 16, 16), dtype=np.uint8), "agent_pos": rng.uniform(0, 512, (3, 2, 2))}
    assert loaded.act(obs, solver="ddim", steps=2).shape == (3, 4, 2)
