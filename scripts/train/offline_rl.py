"""Train, export and evaluate an offline-RL policy (BC, DQL, EDP, IDQL) on a transition dataset.

    DMZOO_DATA_DIR=<datasets> python scripts/train/offline_rl.py --experiment dql_hopper_medium_cpu \
        --run-dir runs/dql-hopper-medium --episodes 30
    python scripts/train/offline_rl.py --algo idql --dataset hopper_medium --set gradient_steps=2000
    python scripts/train/offline_rl.py --study runs/idql-hopper-medium/export --episodes 10   # solver x steps

A config is ``configs/algo/<algo>.yaml`` (the paper's hyper-parameters), optionally overlaid by
``configs/experiment/<name>.yaml`` and by ``--set key.sub=value`` (YAML values). Its keys:
``algo``, ``dataset``, ``gradient_steps`` (batches; Lightning's ``max_steps`` counts every optimizer
step and is derived from it), ``batch_size``, ``data`` (TransitionDataModule options),
``params`` (the algorithm's constructor arguments), ``seed``, ``eval`` (``task``, ``episodes``,
``num_envs``, ``sampling``).

The run folder holds ``config.yaml``, ``checkpoints/last.ckpt`` (resume with ``--resume``),
``export/`` (``config.yaml`` + ``model.safetensors``, loadable with ``dmzoo.algos.load_export``) and
``metrics.json`` (training time, evaluation summary). Under ``--devices N`` (CPU DDP, gloo) the
batch is per rank and the evaluation episodes are split over ranks.
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

import yaml

ROOT = Path(__file__).resolve().parents[2]
CONFIGS = ROOT / "configs"


def deep_update(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    """``base`` with ``over`` merged in recursively (new dict)."""
    out = copy.deepcopy(base)
    for key, value in over.items():
        out[key] = deep_update(out[key], value) if isinstance(value, dict) and isinstance(out.get(key), dict) \
            else copy.deepcopy(value)
    return out


def _read_yaml(path: Path) -> dict[str, Any]:
    if not path.is_file():
        raise FileNotFoundError(f"config {path} not found")
    data = yaml.safe_load(path.read_text()) or {}
    if not isinstance(data, dict):
        raise ValueError(f"{path} must hold a mapping, got {type(data).__name__}")
    return data


def load_config(algo: str | None, experiment: str | None, sets: list[str]) -> dict[str, Any]:
    """Merge the algorithm config, the experiment overlay and ``--set`` overrides."""
    exp = _read_yaml(CONFIGS / "experiment" / f"{experiment}.yaml") if experiment else {}
    name = algo or exp.get("algo")
    if not name:
        raise ValueError("name an algorithm with --algo or an experiment whose config sets 'algo'")
    cfg = deep_update(_read_yaml(CONFIGS / "algo" / f"{name}.yaml"), exp)
    cfg["algo"] = name
    for item in sets:
        if "=" not in item:
            raise ValueError(f"--set expects key=value, got {item!r}")
        key, raw = item.split("=", 1)
        node = cfg
        *parents, leaf = key.split(".")
        for part in parents:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ValueError(f"--set {key}: {part!r} is not a mapping")
        node[leaf] = yaml.safe_load(raw)
    for required in ("dataset", "gradient_steps", "params"):
        if required not in cfg:
            raise ValueError(f"config lacks {required!r} (set it in the experiment or with --set)")
    return cfg


def build(cfg: dict[str, Any]) -> tuple[Any, Any]:
    """The DataModule and the algorithm (normalisers fitted) for a config."""
    from dmzoo.algos.registry import build_algorithm
    from dmzoo.data.datamodule import TransitionDataModule

    dm = TransitionDataModule(cfg["dataset"], batch_size=int(cfg.get("batch_size", 256)),
                              seed=int(cfg.get("seed", 0)), **dict(cfg.get("data", {})))
    dm.setup("fit")
    dims = dm.dims()
    params = dict(cfg["params"])
    params.setdefault("optimizer", {})
    params["optimizer"] = {**params["optimizer"], "total_steps": int(cfg["gradient_steps"])}
    module = build_algorithm(cfg["algo"], {"obs_dim": int(dims["obs"][0]), "action_dim": int(dims["action"][0]),
                                           "seed": int(cfg.get("seed", 0)), **params})
    module.fit_normalizers(dm)
    return dm, module


def make_trainer(cfg: dict[str, Any], module: Any, run_dir: Path, devices: int, log_every: int) -> Any:
    import lightning as L
    from lightning.pytorch.callbacks import ModelCheckpoint

    from dmzoo.algos.offline_rl import ddp_strategy

    n_opt = len(module.optimizer_groups())
    ckpt = ModelCheckpoint(dirpath=run_dir / "checkpoints", save_last=True, save_top_k=0,
                           every_n_train_steps=max(1, int(cfg.get("checkpoint_every", 10_000)) * n_opt))
    return L.Trainer(accelerator="cpu", devices=devices, strategy=ddp_strategy() if devices > 1 else "auto",
                     max_steps=int(cfg["gradient_steps"]) * n_opt, max_epochs=-1, logger=False,
                     callbacks=[ckpt, _Progress(log_every)], enable_progress_bar=False,
                     enable_model_summary=False, num_sanity_val_steps=0, limit_val_batches=0)


class _Progress:
    """Prints the logged losses every ``every`` gradient iterations (rank 0)."""

    def __new__(cls, every: int) -> Any:
        from lightning.pytorch.callbacks import Callback

        class Progress(Callback):
            def __init__(self) -> None:
                self.t0 = time.perf_counter()

            def on_train_batch_end(self, trainer: Any, pl_module: Any, *args: Any) -> None:
                n = int(pl_module.updates)
                if trainer.is_global_zero and n % every == 0:
                    logs = {k.split("/")[-1]: round(float(v), 4) for k, v in trainer.callback_metrics.items()}
                    rate = n / max(time.perf_counter() - self.t0, 1e-9)
                    print(f"[{n}] {rate:.1f} it/s {logs}", flush=True)

        return Progress()


def evaluate_policy(module: Any, ev: dict[str, Any], episodes: int, seed: int, **sampling: Any) -> dict[str, Any]:
    """D4RL-normalised score of ``episodes`` seeded episodes (mean, std, standard error)."""
    from dmzoo.envs import evaluate

    module.eval()
    agent = module.make_agent(seed=seed, **{**dict(ev.get("sampling", {})), **sampling})
    t0 = time.perf_counter()
    result = evaluate(agent, ev.get("task", "hopper"), episodes=episodes, num_envs=int(ev.get("num_envs", 10)),
                      seed=seed)
    summary = {k: float(v) for k, v in result.summary.items()}
    summary["eval_wall_s"] = time.perf_counter() - t0
    return summary


def solver_study(export: Path, episodes: int, seed: int, solvers: list[str], steps: list[int],
                 out: Path, candidates: int | None = None) -> dict[str, Any]:
    """Evaluate one checkpoint with every (solver, steps) pair; writes ``study.json`` and ``study.png``."""
    from dmzoo.algos.export import load_export, read_config

    module = load_export(export)
    ev = read_config(export).get("eval", {})
    table: dict[str, dict[str, Any]] = {}
    for solver in solvers:
        for n in steps:
            extra = {} if candidates is None else {"candidates": candidates}
            s = evaluate_policy(module, ev, episodes, seed, solver=solver, steps=n, **extra)
            table.setdefault(solver, {})[str(n)] = {"score": s["score"], "stderr": s["score_stderr"]}
            print(f"{solver:>18s} steps={n:<3d} score {s['score']:6.1f} +- {s['score_stderr']:.1f}", flush=True)
    out.mkdir(parents=True, exist_ok=True)
    _write_json(out / "study.json", {"export": str(export), "episodes": episodes, "candidates": candidates,
                                     "table": table})
    _plot_study(table, steps, out / "study.png")
    return table


def _plot_study(table: dict[str, dict[str, Any]], steps: list[int], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.5))
    for solver, row in table.items():
        ys = [row[str(n)]["score"] for n in steps]
        es = [row[str(n)]["stderr"] for n in steps]
        ax.errorbar(steps, ys, yerr=es, marker="o", capsize=3, label=solver)
    ax.set_xscale("log")
    ax.set_xticks(steps, [str(n) for n in steps])
    ax.set_xlabel("sampling steps")
    ax.set_ylabel("D4RL-normalised score")
    ax.legend(fontsize=8)
    fig.tight_layout()
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp, dpi=120)
    plt.close(fig)
    os.replace(tmp, path)


def _write_json(path: Path, payload: Any) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(payload, indent=2))
    os.replace(tmp, path)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--algo", help="configs/algo/<name>.yaml (bc, dql, edp, idql)")
    p.add_argument("--experiment", help="configs/experiment/<name>.yaml overlay")
    p.add_argument("--dataset", help="dataset name or store path (overrides the config)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="config override (YAML value)")
    p.add_argument("--run-dir", type=Path, help="run folder (default runs/<algo>-<dataset>)")
    p.add_argument("--resume", help="a Lightning checkpoint to resume from ('last' = the run's last.ckpt)")
    p.add_argument("--devices", type=int, default=1, help="CPU processes (DDP over gloo when > 1)")
    p.add_argument("--threads", type=int, default=1, help="torch threads per process")
    p.add_argument("--episodes", type=int, default=None, help="evaluation episodes (0: skip)")
    p.add_argument("--log-every", type=int, default=1000)
    p.add_argument("--study", type=Path, help="run the sampling-steps x solver study on this export folder")
    p.add_argument("--study-solvers", default="ddpm,ddim,sde-dpmsolver++1,dpmsolver++2m")
    p.add_argument("--study-steps", default="1,2,5,10,20")
    p.add_argument("--study-candidates", type=int, help="candidates per state in the study (default: the model's)")
    args = p.parse_args(argv)

    import torch

    torch.set_num_threads(args.threads)
    try:
        if args.study is not None:
            solver_study(args.study, args.episodes or 10, 0, args.study_solvers.split(","),
                         [int(s) for s in args.study_steps.split(",")], args.run_dir or args.study.parent,
                         args.study_candidates)
            return 0
        cfg = load_config(args.algo, args.experiment, args.set)
        if args.dataset:
            cfg["dataset"] = args.dataset
        run_dir = args.run_dir or ROOT / "runs" / f"{cfg['algo']}-{Path(str(cfg['dataset'])).stem}"
        run_dir.mkdir(parents=True, exist_ok=True)
        dm, module = build(cfg)
    except (ValueError, FileNotFoundError, KeyError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2

    import lightning as L

    from dmzoo.algos.export import save_export

    L.seed_everything(int(cfg.get("seed", 0)), workers=True, verbose=False)
    trainer = make_trainer(cfg, module, run_dir, args.devices, args.log_every)
    if trainer.is_global_zero:
        (run_dir / "config.yaml").write_text(yaml.safe_dump(cfg, sort_keys=False))
    resume = str(run_dir / "checkpoints" / "last.ckpt") if args.resume == "last" else args.resume
    t0 = time.perf_counter()
    trainer.fit(module, datamodule=dm, ckpt_path=resume)
    train_s = time.perf_counter() - t0
    metrics: dict[str, Any] = {"algo": cfg["algo"], "dataset": str(cfg["dataset"]),
                               "gradient_steps": int(module.updates), "train_wall_s": train_s,
                               "devices": args.devices, "threads": args.threads}
    ev = dict(cfg.get("eval", {}))
    if trainer.is_global_zero:
        save_export(module, run_dir / "export", overwrite=True, extra_config={"eval": ev})
    episodes = int(ev.get("episodes", 30)) if args.episodes is None else args.episodes
    if episodes > 0 and trainer.is_global_zero:
        metrics["eval"] = evaluate_policy(module, ev, episodes, seed=10_000)
        print(f"score {metrics['eval']['score']:.1f} +- {metrics['eval']['score_stderr']:.1f} "
              f"(return {metrics['eval']['return_mean']:.0f}, {episodes} episodes)", flush=True)
    if trainer.is_global_zero:
        _write_json(run_dir / "metrics.json", metrics)
    return 0


if __name__ == "__main__":
    sys.exit(main())
