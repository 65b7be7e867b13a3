"""AdaptDiffuser's self-evolution rounds as one command: generate, filter, write, fine-tune, repeat.

Each round

1. draws ``samples`` start states from the training segments of the source dataset and plans from
   them with the guided planner (``sampling``: candidates, steps, ``w_cg`` ...), keeping each
   chosen plan as a synthetic trajectory of ``horizon`` steps;
2. filters them with the discriminator of :class:`~dmzoo.algos.adapt_diffuser.AdaptDiffuser`:
   the dynamics error must not exceed ``max_dynamics_error`` and the value head's return
   estimate must reach ``min_return``. Unset thresholds are calibrated (``filter.reference``) on
   real segments: the ``dynamics_quantile`` of the dynamics error of real plans, the
   ``return_quantile`` of the real segments' values; or on the generated plans themselves, which
   keeps the most consistent and best-valued share of them;
3. writes the accepted trajectories as episodes to ``<out_dir>/round<k>.zarr``, an
   :class:`~dmzoo.data.store.EpisodeStore` with the source's keys (states split back into the
   store keys the observation was assembled from, the planned actions, rewards from the reward
   model, no terminals, the last step truncated; keys the planner does not model, e.g. success
   flags, are copied from the source rows the plan started at, and the card says which);
4. fine-tunes the planner's diffusion model on the source training episodes plus every round's
   accepted episodes, which make up ``finetune.synthetic_fraction`` of the samples (normalisers,
   value head and discriminator unchanged), exports it to ``<out_dir>/round<k>/export`` and, when ``eval`` is
   set, evaluates it.

The acceptance rate and scores of every round go to ``<out_dir>/rounds.json``. Usage::

    python -m dmzoo.algos.adapt_rounds configs/adapt/pointmaze_umaze_cpu.yaml rounds=2 samples=128

The first argument is a YAML file with the keys of :data:`ROUND_DEFAULTS`; ``key=value`` pairs
(dotted for nested keys) override it. The training config (data, model, trainer) is composed
from the ``train`` overrides by :func:`dmzoo.train.compose_config`; ``init`` names an export of a
trained ``adapt_diffuser`` to start from, otherwise round 0 trains one with that config.
"""

from __future__ import annotations

import copy
import json
import os
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from dmzoo.data import TrajectoryDataModule
from dmzoo.data.store import EpisodeStore
from dmzoo.data.trajectory import TrajectoryDataset
from dmzoo.data.windows import EpisodeData

from .options import merged_options
from .planner import segment_values

ROUND_DEFAULTS: dict[str, Any] = {
    "train": [],          # compose_config overrides of the training config (experiment=..., task=...)
    "init": None,         # export folder of a trained adapt_diffuser; None: train one first
    "out_dir": "runs/adapt",
    "rounds": 1,
    "samples": 256,       # synthetic trajectories generated per round
    "plan_batch": 64,     # start states per planner call
    "sampling": {},       # planner options for generation (candidates, steps, w_cg, ...)
    "filter": {"max_dynamics_error": None, "min_return": None, "dynamics_quantile": 0.9, "return_quantile": 0.5,
               "calibration_segments": 1024, "reference": "real"},
    "finetune": {"steps": 500, "lr": 1.0e-4, "synthetic_fraction": 0.5},
    "eval": None,         # {"episodes": 30, "num_envs": 10, "seed": 0, "sampling": {...}}
    "eval_init": True,    # also evaluate the starting model (round 0) when eval is set
    "seed": 0,
    "torch_threads": 1,
}
FILTER_KEYS = ROUND_DEFAULTS["filter"]
EVAL_DEFAULTS: dict[str, Any] = {"episodes": 30, "num_envs": 10, "seed": 0, "sampling": {}}


def round_config(config: Mapping[str, Any]) -> dict[str, Any]:
    """``ROUND_DEFAULTS`` updated by ``config`` (nested ``filter`` / ``finetune`` / ``eval`` merged);
    unknown keys are a ``ValueError``."""
    cfg = merged_options(ROUND_DEFAULTS, config, "rounds config")
    cfg["filter"] = merged_options(FILTER_KEYS, config.get("filter"), "filter")
    cfg["finetune"] = merged_options(ROUND_DEFAULTS["finetune"], config.get("finetune"), "finetune")
    if cfg["eval"] is not None:
        cfg["eval"] = merged_options(EVAL_DEFAULTS, cfg["eval"], "eval")
    if int(cfg["rounds"]) < 1 or int(cfg["samples"]) < 1 or int(cfg["plan_batch"]) < 1:
        raise ValueError(f"rounds, samples and plan_batch must be >= 1, got {cfg['rounds']}, {cfg['samples']}, "
                         f"{cfg['plan_batch']}")
    for key in ("dynamics_quantile", "return_quantile"):
        if not 0.0 <= float(cfg["filter"][key]) <= 1.0:
            raise ValueError(f"filter.{key} must be in [0, 1], got {cfg['filter'][key]}")
    if cfg["filter"]["reference"] not in ("real", "generated"):
        raise ValueError(f"filter.reference must be 'real' or 'generated', got {cfg['filter']['reference']!r}")
    return cfg


def filter_trajectories(dynamics_error: np.ndarray, value: np.ndarray, max_dynamics_error: float,
                        min_return: float) -> np.ndarray:
    """The discriminator's verdict: ``dynamics_error <= max_dynamics_error`` and ``value >= min_return``."""
    dynamics_error, value = np.asarray(dynamics_error, dtype=np.float64), np.asarray(value, dtype=np.float64)
    if dynamics_error.shape != value.shape or dynamics_error.ndim != 1:
        raise ValueError(f"dynamics_error {dynamics_error.shape} and value {value.shape} must be equal 1-d shapes")
    return (dynamics_error <= float(max_dynamics_error)) & (value >= float(min_return))


def _batch(dataset: TrajectoryDataset, index: np.ndarray) -> dict[str, torch.Tensor]:
    return {k: torch.from_numpy(np.ascontiguousarray(v)) for k, v in dataset.__getitems__(index).items()}


@torch.no_grad()
def calibrate_thresholds(module: Any, dataset: TrajectoryDataset, filter_cfg: Mapping[str, Any],
                         rng: np.random.Generator, generated: Mapping[str, np.ndarray] | None = None
                         ) -> tuple[float, float]:
    """``(max_dynamics_error, min_return)``: given values, or quantiles over the real training segments
    (``reference: real``) or over the ``generated`` plans themselves (``reference: generated``: keep
    the most consistent / best-valued share of what the planner produced)."""
    max_err, min_ret = filter_cfg["max_dynamics_error"], filter_cfg["min_return"]
    if filter_cfg.get("reference", "real") == "generated":
        if generated is None:
            raise ValueError("filter.reference='generated' needs the generated plans")
        if max_err is None:
            max_err = float(np.quantile(generated["dynamics_error"], float(filter_cfg["dynamics_quantile"])))
        if min_ret is None:
            min_ret = float(np.quantile(generated["value"], float(filter_cfg["return_quantile"])))
        return float(max_err), float(min_ret)
    if max_err is None:
        n = min(int(filter_cfg["calibration_segments"]), len(dataset))
        batch = _batch(dataset, rng.choice(len(dataset), n, replace=False))
        plans = module.normalize_plan(batch["obs"], batch["action"])
        err = module.dynamics_error(plans, batch["mask"].bool()).cpu().numpy()
        max_err = float(np.quantile(err, float(filter_cfg["dynamics_quantile"])))
    if min_ret is None:
        min_ret = float(np.quantile(segment_values(dataset), float(filter_cfg["return_quantile"])))
    return float(max_err), float(min_ret)


@torch.no_grad()
def generate(module: Any, dataset: TrajectoryDataset, samples: int, plan_batch: int, sampling: Mapping[str, Any],
             generator: torch.Generator, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Plan from ``samples`` random training-segment starts: normalised plans, states / actions in
    environment units, the discriminator's numbers and the source row each plan started at."""
    starts = rng.choice(len(dataset), samples, replace=samples > len(dataset))
    out: dict[str, list[np.ndarray]] = {k: [] for k in ("plans", "states", "actions", "dynamics_error", "value",
                                                        "reward", "start_row")}
    for i in range(0, samples, plan_batch):
        index = starts[i: i + plan_batch]
        obs = _batch(dataset, index)["obs"][:, 0]
        plan = module.plan(obs, generator=generator, **dict(sampling))
        states, actions = module.split_plan(plan.trajectory)
        out["plans"].append(plan.trajectory.cpu().numpy())
        out["states"].append(states.cpu().numpy())
        out["actions"].append(actions.clamp(-1.0, 1.0).cpu().numpy())
        out["dynamics_error"].append(module.dynamics_error(plan.trajectory).cpu().numpy())
        out["value"].append(module.predicted_value(plan.trajectory).cpu().numpy())
        out["reward"].append(module.predicted_rewards(plan.trajectory).cpu().numpy())
        out["start_row"].append(np.take(dataset.starts, index) + np.take(dataset.offsets, index))
    return {k: np.concatenate(v) for k, v in out.items()}


def obs_layout(datamodule: TrajectoryDataModule, source: EpisodeStore) -> list[tuple[str, int, int]]:
    """``(store key, first column, last column + 1)`` of every store key the planner's ``obs`` is made of."""
    if "obs" in datamodule.concat_keys:
        parts, col = [], 0
        for key, cols in datamodule.concat_keys["obs"]:
            if cols != slice(None):
                raise ValueError(f"concat_keys['obs'] takes a column slice of {key!r}; a round can only write "
                                 "whole store keys back")
            width = int(np.prod(source.shapes()[key][0]))
            parts.append((key, col, col + width))
            col += width
        return parts
    key = datamodule.store_key("obs")
    return [(key, 0, int(np.prod(source.shapes()[key][0])))]


def write_synthetic_store(path: Path, datamodule: TrajectoryDataModule, generated: Mapping[str, np.ndarray],
                          accepted: np.ndarray, card: Mapping[str, Any]) -> Path | None:
    """Write the accepted plans as episodes with the source store's keys (see the module docstring).

    Returns the store path, or ``None`` when nothing was accepted (no empty store is written)."""
    idx = np.nonzero(accepted)[0]
    if idx.size == 0:
        return None
    source = EpisodeStore.open(datamodule.path)
    layout = obs_layout(datamodule, source)
    horizon = generated["states"].shape[1]
    shapes = source.shapes()
    n_rows = source.num_steps
    ends = source.episode_ends
    action_key, reward_key = datamodule.store_key("action"), datamodule.store_key("reward")
    written = {k for k, _, _ in layout} | {action_key, reward_key, "terminal", "truncated"}
    context = [k for k in source.keys if k not in written]
    data: dict[str, np.ndarray] = {}
    states = generated["states"][idx].reshape(idx.size * horizon, -1)
    for key, lo, hi in layout:
        data[key] = states[:, lo:hi].reshape(-1, *shapes[key][0]).astype(shapes[key][1])
    data[action_key] = generated["actions"][idx].reshape(idx.size * horizon, -1).astype(shapes[action_key][1])
    data[reward_key] = generated["reward"][idx].reshape(-1).astype(shapes.get(reward_key, ((), "float32"))[1])
    if "terminal" in source.keys:
        data["terminal"] = np.zeros(idx.size * horizon, dtype=bool)
    if "truncated" in source.keys:
        trunc = np.zeros((idx.size, horizon), dtype=bool)
        trunc[:, -1] = True
        data["truncated"] = trunc.reshape(-1)
    if context:
        # rows of the source at the same time steps, clipped to the episode the plan started in
        first = generated["start_row"][idx].astype(np.int64)
        episode_end = ends[np.searchsorted(ends, first, side="right")]
        rows = np.minimum(first[:, None] + np.arange(horizon), episode_end[:, None] - 1).reshape(-1)
        for key in context:
            arr = source.array(key)
            data[key] = np.asarray(arr[: n_rows])[rows] if arr.shape[0] == n_rows else None
        data = {k: v for k, v in data.items() if v is not None}
    source.close()
    with EpisodeStore.create(path, attrs={"source": "adapt_diffuser"}, overwrite=True) as store:
        store.append_episodes(data, np.full(idx.size, horizon, dtype=np.int64))
        store.set_card({**dict(card), "dataset": path.stem, "episodes": int(idx.size), "steps": int(idx.size * horizon),
                        "context_keys_copied_from_source": context})
    return path


class MixedSegments(torch.utils.data.Dataset):
    """Segments of a real and a synthetic :class:`TrajectoryDataset`, the synthetic ones drawn with
    probability ``synthetic_fraction`` per sample (a few hundred synthetic plans next to a million
    real windows would otherwise never be seen). The synthetic windows are indexed cyclically."""

    def __init__(self, real: TrajectoryDataset, synthetic: TrajectoryDataset, synthetic_fraction: float) -> None:
        if not 0.0 < synthetic_fraction < 1.0:
            raise ValueError(f"synthetic_fraction must be in (0, 1), got {synthetic_fraction}")
        if len(synthetic) == 0:
            raise ValueError("the synthetic dataset has no segments")
        self.real, self.synthetic = real, synthetic
        self.n_real = len(real)
        self.n_synthetic = max(1, round(self.n_real * synthetic_fraction / (1.0 - synthetic_fraction)))

    def __len__(self) -> int:
        return self.n_real + self.n_synthetic

    def __getitems__(self, indices: Sequence[int] | np.ndarray) -> dict[str, np.ndarray]:
        idx = np.asarray(indices, dtype=np.int64)
        is_real = idx < self.n_real
        parts = []
        if is_real.any():
            parts.append(self.real.__getitems__(idx[is_real]))
        if (~is_real).any():
            parts.append(self.synthetic.__getitems__((idx[~is_real] - self.n_real) % len(self.synthetic)))
        keys = set.intersection(*(set(p) for p in parts))
        return {k: np.concatenate([p[k] for p in parts]) for k in sorted(keys)}

    def __getitem__(self, index: int) -> dict[str, Any]:
        from dmzoo.data.windows import unbatch

        return unbatch(self.__getitems__([index]), 0)


class MergedTrajectoryDataModule(TrajectoryDataModule):
    """A trajectory DataModule over the source's training episodes plus every episode of the ``extra``
    stores (same keys and options; they add no validation episodes). With ``synthetic_fraction``
    the extra episodes' segments make up that share of the training samples; without it they are
    simply appended."""

    def __init__(self, dataset: str | os.PathLike, extra: Sequence[str | os.PathLike],
                 synthetic_fraction: float | None = None, **options: Any) -> None:
        super().__init__(dataset, **options)
        self.extra = [Path(p) for p in extra]
        self.synthetic_fraction = synthetic_fraction
        self._options = options

    def setup(self, stage: str | None = None) -> None:
        if self.data is not None:
            return
        super().setup(stage)
        if not self.extra:
            return
        assert self.data is not None
        parts = [self.data]
        for path in self.extra:
            other = TrajectoryDataModule(path, **{**self._options, "val_fraction": 0.0, "max_episodes": None})
            other.setup("fit")
            assert other.data is not None
            parts.append(other.data)
        keys = sorted(set.intersection(*(set(p.arrays) for p in parts)))
        offsets = np.cumsum([0] + [int(p.episode_ends[-1]) for p in parts[:-1]])
        merged = EpisodeData(arrays={k: np.concatenate([np.asarray(p.arrays[k]) for p in parts]) for k in keys},
                             episode_ends=np.concatenate([p.episode_ends + o for p, o in zip(parts, offsets)]))
        first_extra = self.data.num_episodes
        real_train = self.train_episodes
        synthetic = np.arange(first_extra, merged.num_episodes)
        self.data = merged
        self.train_episodes = np.concatenate([real_train, synthetic])
        if self.synthetic_fraction is None:
            self.train_dataset = self.make_dataset(merged, self.train_episodes)
        else:
            self.train_dataset = MixedSegments(self.make_dataset(merged, real_train), self.make_dataset(merged, synthetic),
                                               float(self.synthetic_fraction))
        self.val_dataset = self.make_dataset(merged, self.val_episodes) if self.val_episodes.size else None


def finetune(module: Any, datamodule: TrajectoryDataModule, steps: int, lr: float) -> None:
    """``steps`` gradient iterations of the diffusion model on ``datamodule`` with a cosine decay from
    ``lr``; the value head and the discriminator stay frozen (see :mod:`dmzoo.algos.adapt_diffuser`)."""
    import lightning as L

    module.optimizer_params = {**module.optimizer_params, "lr": float(lr), "total_steps": int(steps)}
    module.heads_frozen = True
    per_batch = len(module.optimizer_groups())  # Lightning's global_step counts optimizer steps
    trainer = L.Trainer(max_steps=int(steps) * per_batch, accelerator="cpu", devices=1, logger=False,
                        enable_checkpointing=False, enable_progress_bar=False, enable_model_summary=False,
                        num_sanity_val_steps=0, limit_val_batches=0)
    module.train()
    try:
        trainer.fit(module, datamodule=datamodule)
    finally:
        module.heads_frozen = False
        module.eval()


def evaluate_planner(module: Any, task: str, eval_cfg: Mapping[str, Any]) -> dict[str, float]:
    """The environment score of the planner (``dmzoo.envs.evaluate`` summary)."""
    from dmzoo.envs import evaluate

    agent = module.make_agent(seed=int(eval_cfg["seed"]), **dict(eval_cfg["sampling"]))
    result = evaluate(agent, task, episodes=int(eval_cfg["episodes"]), num_envs=int(eval_cfg["num_envs"]),
                      seed=int(eval_cfg["seed"]))
    return {k: float(v) for k, v in result.summary.items()}


def _write_json(path: Path, payload: Any) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(payload, indent=2))
    os.replace(tmp, path)


def run_rounds(config: Mapping[str, Any]) -> list[dict[str, Any]]:
    """Run the configured rounds; returns (and writes to ``<out_dir>/rounds.json``) one summary per round."""
    from omegaconf import OmegaConf

    from dmzoo.algos import load_export, save_export
    from dmzoo.train import build_datamodule, compose_config, train

    cfg = round_config(config)
    if cfg["torch_threads"]:
        torch.set_num_threads(int(cfg["torch_threads"]))
    out_dir = Path(cfg["out_dir"]).expanduser().absolute()
    out_dir.mkdir(parents=True, exist_ok=True)
    train_cfg = OmegaConf.to_container(compose_config(list(cfg["train"])), resolve=True)
    if train_cfg["algo"]["name"] != "adapt_diffuser":
        raise ValueError(f"the rounds fine-tune an adapt_diffuser; the train config builds {train_cfg['algo']['name']!r}")
    if cfg["init"] is None:
        module = train(train_cfg, run_dir=out_dir / "round0").module
    else:
        module = load_export(cfg["init"])
        if getattr(module, "algorithm_name", None) != "adapt_diffuser":
            raise ValueError(f"init={cfg['init']} holds a {getattr(module, 'algorithm_name', '?')!r} model; "
                             "the rounds need an adapt_diffuser export")
    module.eval()
    source_dm = build_datamodule(train_cfg)
    source_dm.setup("fit")
    rng = np.random.default_rng(int(cfg["seed"]))
    generator = torch.Generator().manual_seed(int(cfg["seed"]))
    task = train_cfg["task"]["name"]
    summaries: list[dict[str, Any]] = []
    if cfg["eval"] is not None and cfg["eval_init"]:
        summaries.append({"round": 0, "score": evaluate_planner(module, task, cfg["eval"])})
        _write_json(out_dir / "rounds.json", summaries)
    stores: list[Path] = []
    for k in range(1, int(cfg["rounds"]) + 1):
        dataset = source_dm.train_dataset
        gen = generate(module, dataset, int(cfg["samples"]), int(cfg["plan_batch"]), cfg["sampling"], generator, rng)
        max_err, min_ret = calibrate_thresholds(module, dataset, cfg["filter"], rng, gen)
        accepted = filter_trajectories(gen["dynamics_error"], gen["value"], max_err, min_ret)
        summary: dict[str, Any] = {
            "round": k, "generated": int(accepted.size), "accepted": int(accepted.sum()),
            "acceptance_rate": float(accepted.mean()),
            "passed_dynamics": float((gen["dynamics_error"] <= max_err).mean()),
            "passed_return": float((gen["value"] >= min_ret).mean()),
            "max_dynamics_error": max_err, "min_return": min_ret}
        store = write_synthetic_store(out_dir / f"round{k}.zarr", source_dm, gen, accepted, card={
            "round": k, "source_dataset": str(source_dm.path), "generated": summary["generated"],
            "accepted": summary["accepted"], "max_dynamics_error": max_err, "min_return": min_ret,
            "sampling": dict(cfg["sampling"])})
        if store is not None:
            stores.append(store)
        summary["store"] = None if store is None else str(store)
        options = {"horizon": source_dm.horizon, "keys": source_dm.keys, "discount": source_dm.discount,
                   "terminal_penalty": source_dm.terminal_penalty, "padding": source_dm.padding,
                   "batch_size": source_dm.batch_size, "val_fraction": source_dm.val_fraction, "seed": source_dm.seed,
                   "key_map": source_dm.key_map or None, "max_episodes": source_dm.max_episodes,
                   "concat_keys": {n: [k_ if c == slice(None) else f"{k_}[{c.start or ''}:{c.stop or ''}]"
                                       for k_, c in parts] for n, parts in source_dm.concat_keys.items()} or None}
        merged = MergedTrajectoryDataModule(source_dm.path, stores,
                                            synthetic_fraction=cfg["finetune"]["synthetic_fraction"], **options)
        finetune(module, merged, int(cfg["finetune"]["steps"]), float(cfg["finetune"]["lr"]))
        summary["export"] = str(save_export(module, out_dir / f"round{k}" / "export", overwrite=True,
                                            extra_config={"task": task, "dataset": train_cfg["task"]["dataset"],
                                                          "adapt_round": k}))
        if cfg["eval"] is not None:
            summary["score"] = evaluate_planner(module, task, cfg["eval"])
        summaries.append(summary)
        _write_json(out_dir / "rounds.json", summaries)
        print(json.dumps({key: summary[key] for key in ("round", "generated", "accepted", "acceptance_rate")}))
    return summaries


def load_round_config(path: str | os.PathLike, overrides: Sequence[str] = ()) -> dict[str, Any]:
    """A rounds config from a YAML file with ``key=value`` overrides (dotted keys for nested values)."""
    from omegaconf import OmegaConf

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"rounds config {path} not found (see configs/adapt/)")
    cfg = OmegaConf.merge(OmegaConf.load(path), OmegaConf.from_dotlist(list(overrides)))
    return copy.deepcopy(OmegaConf.to_container(cfg, resolve=True))


def main(argv: Sequence[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    if not args or args[0] in ("-h", "--help"):
        print("usage: python -m dmzoo.algos.adapt_rounds CONFIG.yaml [key=value ...]")
        return 0 if args else 2
    bad = [a for a in args[1:] if "=" not in a]
    if bad:
        print(f"error: overrides must be key=value, got {bad}", file=sys.stderr)
        return 2
    try:
        run_rounds(load_round_config(args[0], args[1:]))
    except (ValueError, FileNotFoundError, KeyError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
