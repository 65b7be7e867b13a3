"""SynthER on hopper_medium_replay: train, measure fidelity, upsample, and compare one offline-RL
algorithm trained on the original vs the SynthER-augmented data (docs/results_synther.md).

    DMZOO_DATA_DIR=<datasets> python scripts/train/synther_results.py --root runs/synther-study

Stages (each skips work whose output exists, so an interrupted run continues):

1. ``train``: ``dmzoo train experiment=synther_hopper_medium_replay_cpu`` (through :func:`dmzoo.train.train`).
2. ``fidelity``: synthesise transitions with DDIM at several step counts and compare them with the
   simulator: every synthetic ``(s, a)`` is loaded into Hopper-v5 (``qpos = [0, s[:5]]``,
   ``qvel = s[5:]``), stepped with ``a``, and the simulator's ``s'``, ``r`` and termination are
   compared with the synthesised ones (SynthER's "dynamics error"). Real transitions go through the
   same check as the baseline (their error is not zero only where the dataset clipped velocities
   to +-10).
3. ``upsample``: :func:`dmzoo.algos.synthesize.upsample_dataset` writes the augmented store (the
   real episodes plus synthetic one-step episodes, ``--ratio`` times the source in all).
4. ``downstream``: ``--algo`` (BC by default) trained with the same preset, budget and seeds on
   both stores, each evaluated on ``--episodes`` seeded episodes (D4RL-normalised score).

Everything lands in ``<root>/results.json``; the markdown tables are printed at the end.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

SOURCE = "hopper_medium_replay"
SYNTHER_PRESET = "synther_hopper_medium_replay_cpu"


def _write_json(path: Path, payload: Any) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(payload, indent=2, default=float))
    os.replace(tmp, path)


def _read_json(path: Path) -> dict[str, Any]:
    return json.loads(path.read_text()) if path.is_file() else {}


# ---------------------------------------------------------------------------------- stages
def train_synther(root: Path, overrides: list[str]) -> Path:
    """Train SynthER with the CPU preset; returns its export folder (EMA weights)."""
    from dmzoo.train import compose_config, train

    run_dir = root / "synther"
    export = run_dir / "export"
    if (export / "model.safetensors").is_file():
        return export
    cfg = compose_config([f"experiment={SYNTHER_PRESET}", "trainer.enable_progress_bar=false", *overrides])
    result = train(cfg, run_dir=run_dir)
    _write_json(run_dir / "train_summary.json", {"train_time_s": result.train_time_s, **result.metrics})
    return result.export_dir or export


def hopper_dynamics_check(obs: np.ndarray, action: np.ndarray) -> dict[str, np.ndarray]:
    """Step Hopper-v5 from every ``(s, a)``: the simulator's ``next_obs``, ``reward`` and ``terminal``."""
    import gymnasium as gym

    env = gym.make("Hopper-v5").unwrapped
    env.reset(seed=0)
    n = obs.shape[0]
    nxt, rew, term = np.zeros_like(obs, dtype=np.float64), np.zeros(n), np.zeros(n, dtype=bool)
    for i in range(n):
        env.set_state(np.concatenate([[0.0], obs[i, :5]]), obs[i, 5:].astype(np.float64))
        o, r, terminated, _, _ = env.step(action[i].astype(np.float64))
        nxt[i], rew[i], term[i] = o, r, terminated
    env.close()
    return {"next_obs": nxt, "reward": rew, "terminal": term}


def fidelity_metrics(sample: dict[str, np.ndarray], real: dict[str, np.ndarray]) -> dict[str, float]:
    """Dynamics error against the simulator and marginal agreement with the real data."""
    sim = hopper_dynamics_check(sample["obs"], sample["action"])
    scale = real["next_obs"].std(0) + 1e-6  # per-dimension, so every state dimension counts alike
    err = (sample["next_obs"] - sim["next_obs"]) / scale
    fields = ("obs", "action", "next_obs")
    real_mean = np.concatenate([real[k].mean(0) for k in fields] + [[real["reward"].mean()]])
    real_std = np.concatenate([real[k].std(0) for k in fields] + [[real["reward"].std()]]) + 1e-6
    mean = np.concatenate([sample[k].mean(0) for k in fields] + [[sample["reward"].mean()]])
    std = np.concatenate([sample[k].std(0) for k in fields] + [[sample["reward"].std()]])
    return {
        "dynamics_mse_normalized": float(np.mean(err ** 2)),
        "reward_mae": float(np.mean(np.abs(sample["reward"] - sim["reward"]))),
        "terminal_agreement": float(np.mean(sample["terminal"].astype(bool) == sim["terminal"])),
        "terminal_rate": float(np.mean(sample["terminal"])),
        "marginal_mean_gap_in_std": float(np.mean(np.abs(mean - real_mean) / real_std)),
        "marginal_std_ratio": float(np.mean(std / real_std)),
    }


def fidelity(root: Path, export: Path, steps_list: list[int], n: int, seed: int) -> dict[str, Any]:
    """Fidelity of ``n`` synthetic transitions per DDIM step count, and of ``n`` real ones."""
    import torch

    from dmzoo.algos import load_export
    from dmzoo.data.datamodule import TransitionDataModule

    out_file = root / "fidelity.json"
    done = _read_json(out_file)
    dm = TransitionDataModule(SOURCE, batch_size=256)
    dm.setup("fit")
    ds = dm.train_dataset
    real_all = ds.__getitems__(np.arange(len(ds)))
    real_all = {k: (v[:, 0] if k in ("reward", "terminal") else v) for k, v in real_all.items()}
    if "real" not in done:
        pick = np.random.default_rng(seed).choice(len(ds), size=n, replace=False)
        done["real"] = fidelity_metrics({k: v[pick] for k, v in real_all.items()}, real_all)
        _write_json(out_file, done)
    module = load_export(export)
    for steps in steps_list:
        key = f"ddim-{steps}"
        if key in done:
            continue
        t0 = time.process_time()
        sample = module.synthesize(n, solver="ddim", steps=steps, generator=torch.Generator().manual_seed(seed))
        cpu_s = time.process_time() - t0
        done[key] = {**fidelity_metrics(sample, real_all), "synthesis_cpu_s_per_1k": 1000 * cpu_s / n}
        print(f"fidelity {key}: {done[key]}", flush=True)
        _write_json(out_file, done)
    return done


def upsample(root: Path, export: Path, ratio: float, steps: int, seed: int) -> Path:
    """The augmented store: the source's episodes plus synthetic ones, ``ratio`` x the source in all."""
    from dmzoo.algos.synthesize import upsample_dataset
    from dmzoo.data.store import EpisodeStore
    from dmzoo.data.tasks import resolve_dataset

    out = root / f"{SOURCE}_synther_x{ratio:g}.zarr"
    if out.exists():
        return out
    source_steps = EpisodeStore.open(resolve_dataset(SOURCE)).num_steps
    t0 = time.perf_counter()
    size = int(round(ratio * source_steps))
    upsample_dataset(export, SOURCE, out, size, mix="augmented", steps=steps,
                     seed=seed, progress=True,
                     command=f"dmzoo synthesize model={export} dataset={SOURCE} size={size} mix=augmented "
                             f"steps={steps} seed={seed} out={out.name}")
    info = _read_json(root / "results.json")
    info["upsample"] = {"store": str(out), "ratio": ratio, "steps": steps, "wall_s": time.perf_counter() - t0}
    _write_json(root / "results.json", info)
    return out


def downstream(root: Path, algo: str, dataset: str, label: str, seed: int, episodes: int,
               extra: list[str]) -> dict[str, Any]:
    """Train ``algo`` on ``dataset`` with its hopper_medium_replay CPU preset, evaluate ``episodes`` episodes."""
    from dmzoo.algos import load_export
    from dmzoo.envs import evaluate
    from dmzoo.train import compose_config, train

    run_dir = root / f"{algo}-{label.replace(' ', '')}-seed{seed}"
    summary_file = run_dir / "eval.json"
    if summary_file.is_file():
        return _read_json(summary_file)
    export = run_dir / "export"
    train_s = None
    if not (export / "model.safetensors").is_file():
        cfg = compose_config([f"experiment={algo}_{SOURCE}_cpu", f"task.dataset={dataset}", f"seed={seed}",
                              "callbacks.rollout=null", "trainer.enable_progress_bar=false", *extra])
        train_s = train(cfg, run_dir=run_dir).train_time_s
    module = load_export(export)
    t0 = time.perf_counter()
    result = evaluate(module.make_agent(seed=seed), "hopper", episodes=episodes, num_envs=10, seed=10_000)
    out = {"algo": algo, "data": label, "dataset": dataset, "seed": seed, "episodes": episodes,
           "train_time_s": train_s, "eval_wall_s": time.perf_counter() - t0,
           "episode_scores": [float(r.score) for r in result.records],
           **{k: float(v) for k, v in result.summary.items()}}
    _write_json(summary_file, out)
    print(f"{algo} on {label} (seed {seed}): score {out['score']:.1f} +- {out['score_stderr']:.1f}", flush=True)
    return out


# ---------------------------------------------------------------------------------- report
def pooled(rows: list[dict[str, Any]]) -> tuple[float, float, int]:
    """Mean and standard error of the per-episode scores pooled over the runs (seeds) of ``rows``."""
    scores = np.concatenate([np.asarray(r["episode_scores"], dtype=np.float64) for r in rows])
    return float(scores.mean()), float(scores.std(ddof=1) / np.sqrt(scores.size)), int(scores.size)


def report(results: dict[str, Any]) -> str:
    lines = ["| sample | dynamics MSE (per-dim std units) | reward MAE | terminal agreement | "
             "mean gap (std units) | std ratio | CPU s / 1k |", "|---|---|---|---|---|---|---|"]
    for key, f in results.get("fidelity", {}).items():
        lines.append(f"| {key} | {f['dynamics_mse_normalized']:.4f} | {f['reward_mae']:.3f} | "
                     f"{f['terminal_agreement']:.3f} | {f['marginal_mean_gap_in_std']:.3f} | "
                     f"{f['marginal_std_ratio']:.3f} | {f.get('synthesis_cpu_s_per_1k', float('nan')):.2f} |")
    lines += ["", "| data | algo | seeds | episodes | score (mean +- s.e.) |", "|---|---|---|---|---|"]
    by_data: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for row in results.get("downstream", []):
        by_data.setdefault((row["algo"], row["data"]), []).append(row)
    for (algo, data), rows in by_data.items():
        mean, se, n = pooled(rows)
        lines.append(f"| {data} | {algo} | {','.join(str(r['seed']) for r in rows)} | {n} | {mean:.1f} +- {se:.1f} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--root", type=Path, required=True, help="folder of every run and store of this study")
    p.add_argument("--stages", default="train,fidelity,upsample,downstream")
    p.add_argument("--synther-set", action="append", default=[], metavar="KEY=VALUE",
                   help="extra Hydra override of the SynthER run")
    p.add_argument("--fidelity-steps", default="8,16,32,128")
    p.add_argument("--fidelity-samples", type=int, default=2000)
    p.add_argument("--ratio", type=float, default=5.0, help="augmented store size / source size")
    p.add_argument("--upsample-steps", type=int, default=16, help="DDIM steps of the upsampling")
    p.add_argument("--algo", default="bc")
    p.add_argument("--seeds", default="0")
    p.add_argument("--episodes", type=int, default=30)
    p.add_argument("--algo-set", action="append", default=[], metavar="KEY=VALUE")
    args = p.parse_args(argv)

    import torch

    torch.set_num_threads(1)
    args.root.mkdir(parents=True, exist_ok=True)
    stages = set(args.stages.split(","))
    export = args.root / "synther" / "export"
    if "train" in stages:
        export = train_synther(args.root, args.synther_set)
    results = _read_json(args.root / "results.json")
    if "fidelity" in stages:
        results["fidelity"] = fidelity(args.root, export, [int(s) for s in args.fidelity_steps.split(",")],
                                       args.fidelity_samples, seed=0)
        _write_json(args.root / "results.json",
                    {**_read_json(args.root / "results.json"), "fidelity": results["fidelity"]})
    if "upsample" in stages or "downstream" in stages:
        augmented = upsample(args.root, export, args.ratio, args.upsample_steps, seed=0)
    if "downstream" in stages:
        data = [("original", SOURCE), (f"augmented x{args.ratio:g}", str(augmented))]
        rows = [downstream(args.root, args.algo, dataset, label, seed, args.episodes, args.algo_set)
                for seed in [int(s) for s in args.seeds.split(",")] for label, dataset in data]
        results = _read_json(args.root / "results.json")
        fresh = {(r["algo"], r["data"], r["seed"]) for r in rows}
        kept = [r for r in results.get("downstream", []) if (r["algo"], r["data"], r["seed"]) not in fresh]
        results["downstream"] = kept + rows
        _write_json(args.root / "results.json", results)
    print(report(_read_json(args.root / "results.json")))
    return 0


if __name__ == "__main__":
    sys.exit(main())
