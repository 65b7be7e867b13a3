#!/usr/bin/env python
"""Loader throughput vs. training throughput, measured in one run on this machine.

Measures, at batch 256 through a real ``DataLoader`` (``batched_collate``, main process):

* sequence windows (H=16, To=2, Ta=8) over a 100 k-step store of Hopper-sized data;
* planner segments (H=32 with values) over the same store;
* transitions over a 1 M-step store;
* for reference, window slicing straight from Zarr (what loading into memory avoids);

and the training step rate of a small MLP denoiser (3x256, DQL-sized) on the same batches. The
last line is ``data_vs_train: <ratio>``: samples/s of the slower of the sequence and transition
samplers over samples/s the training step consumes. The target is >= 20.

    python scripts/bench/data_throughput.py [--seconds 2] [--threads 1]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from torch import nn

from dmzoo.data.sequence import SequenceDataset
from dmzoo.data.store import EpisodeStore
from dmzoo.data.trajectory import TrajectoryDataset
from dmzoo.data.transition import TransitionDataset
from dmzoo.data.windows import EpisodeData, EpochBatchSampler, batched_collate

OBS_DIM, ACT_DIM, EPISODE_LEN, BATCH = 11, 3, 1000, 256


def synthetic(num_steps: int, seed: int = 0) -> EpisodeData:
    """Hopper-shaped episodes of 1000 steps with random values (contents do not affect speed)."""
    rng = np.random.default_rng(seed)
    ends = np.arange(EPISODE_LEN, num_steps + 1, EPISODE_LEN, dtype=np.int64)
    arrays = {"obs": rng.normal(size=(num_steps, OBS_DIM)).astype(np.float32),
              "action": rng.uniform(-1, 1, (num_steps, ACT_DIM)).astype(np.float32),
              "reward": rng.normal(size=num_steps).astype(np.float32),
              "terminal": np.zeros(num_steps, dtype=bool), "truncated": np.zeros(num_steps, dtype=bool)}
    arrays["truncated"][ends - 1] = True
    return EpisodeData(arrays, ends)


def loader_rate(dataset: torch.utils.data.Dataset, seconds: float) -> float:
    """Samples per second drawn through a shuffling DataLoader for about ``seconds``."""
    # the same loader the DataModules build: numpy index batches, one gather per key
    loader = torch.utils.data.DataLoader(dataset, batch_sampler=EpochBatchSampler(len(dataset), BATCH),
                                         collate_fn=batched_collate)
    n, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        for _ in loader:
            n += BATCH
            if time.perf_counter() - start >= seconds:
                break
    return n / (time.perf_counter() - start)


def zarr_window_rate(data: EpisodeData, seconds: float) -> float:
    """Windows per second when every window is sliced from Zarr instead of memory."""
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench.zarr"
        with EpisodeStore.create(path) as store:
            store.append_episodes(data.arrays, data.episode_lengths)
        arrays = {k: EpisodeStore.open(path).array(k) for k in ("obs", "action")}
        rng = np.random.default_rng(0)
        n, start = 0, time.perf_counter()
        while time.perf_counter() - start < seconds:
            t = int(rng.integers(0, data.episode_ends[-1] - 16))
            _ = arrays["obs"][t:t + 2], arrays["action"][t:t + 16]
            n += 1
        return n / (time.perf_counter() - start)


class SmallDenoiser(nn.Module):
    """DQL-sized MLP: (noisy action, time, obs) -> noise."""

    def __init__(self, hidden: int = 256) -> None:
        super().__init__()
        self.net = nn.Sequential(nn.Linear(ACT_DIM + 1 + OBS_DIM, hidden), nn.Mish(), nn.Linear(hidden, hidden),
                                 nn.Mish(), nn.Linear(hidden, hidden), nn.Mish(), nn.Linear(hidden, ACT_DIM))

    def forward(self, x: torch.Tensor, t: torch.Tensor, obs: torch.Tensor) -> torch.Tensor:
        return self.net(torch.cat([x, t[:, None], obs], dim=1))


def train_rate(batches: list[dict[str, torch.Tensor]], seconds: float) -> float:
    """Samples per second consumed by denoising-loss training steps (forward, backward, Adam)."""
    model = SmallDenoiser()
    opt = torch.optim.Adam(model.parameters(), lr=3e-4)
    n, i, start = 0, 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        b = batches[i % len(batches)]
        i += 1
        t = torch.rand(BATCH)
        noise = torch.randn_like(b["action"])
        xt = (1 - t[:, None]) * b["action"] + t[:, None] * noise
        loss = nn.functional.mse_loss(model(xt, t, b["obs"]), noise)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        n += BATCH
    return n / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=2.0, help="measuring time per rate")
    # One thread by default: the loader runs in one process too, and on a shared machine more
    # threads oversubscribe the cores and make the training rate (and the ratio) noisy.
    parser.add_argument("--threads", type=int, default=1, help="torch threads for the training step (default 1)")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    small, large = synthetic(100_000), synthetic(1_000_000, seed=1)
    seq = SequenceDataset(small, horizon=16, obs_horizon=2, action_horizon=8)
    traj = TrajectoryDataset(small, horizon=32)
    trans = TransitionDataset(large, reward_normalization="returns_range")
    rates = {"sequence windows (H=16, 100k steps)": loader_rate(seq, args.seconds),
             "transitions (1M steps)": loader_rate(trans, args.seconds)}
    # Planner segments feed a UNet/transformer over H=32 (far slower than the MLP below), so
    # they are reported but not part of the ratio, which compares like with like.
    planner = loader_rate(traj, args.seconds)
    zarr_rate = zarr_window_rate(small, min(args.seconds, 1.0))
    batches = [batched_collate(trans.__getitems__(np.random.default_rng(i).integers(0, len(trans), BATCH)))
               for i in range(8)]
    train = train_rate(batches, args.seconds)
    print(f"torch threads: {torch.get_num_threads()}, batch {BATCH}")
    for name, rate in rates.items():
        print(f"{name:<40} {rate:>12,.0f} samples/s")
    print(f"{'planner segments (H=32, 100k steps)':<40} {planner:>12,.0f} samples/s")
    print(f"{'windows sliced from zarr (reference)':<40} {zarr_rate:>12,.0f} samples/s")
    print(f"{'training, small MLP denoiser':<40} {train:>12,.0f} samples/s")
    print(f"data_vs_train: {min(rates.values()) / train:.1f}")


if __name__ == "__main__":
    main()
