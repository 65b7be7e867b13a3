"""Training: build the DataModule, algorithm, callbacks, loggers and Trainer from one config and fit.

Python API (no Hydra, no change of working directory)::

    from dmzoo.train import compose_config, train
    cfg = compose_config(["algo=dp", "task=pusht", "trainer.max_steps=2000"])
    result = train(cfg, run_dir="runs/dp-pusht")   # or train({...plain dict...})
    result.export_dir                               # config.yaml + model.safetensors (EMA weights)

Command line (Hydra overrides)::

    dmzoo train algo=dp task=pusht trainer.max_steps=2000
    python -m dmzoo.train experiment=dp_pusht_cpu
    dmzoo train -m algo=dp,dbc seed=0,1        # a multirun sweep, one run folder per job

A run folder holds ``config.yaml`` (the resolved config), ``checkpoints/`` (Lightning checkpoints
for resuming: ``resume=last``), ``csv/`` and ``tensorboard/`` logs, ``metrics.json`` and
``export/`` (the EMA model, see :func:`dmzoo.algos.save_export`).
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

CONFIG_NAME = "train"
RUN_DIR_ENV = "DMZOO_RUN_DIR"  # fixed by the launching process, so re-launched DDP ranks share one folder


def config_dir() -> Path:
    """The folder of the Hydra configs: ``configs/`` of a source checkout, else the installed ``dmzoo/configs``."""
    here = Path(__file__).resolve().parent
    for candidate in (here.parent / "configs", here / "configs"):
        if (candidate / f"{CONFIG_NAME}.yaml").is_file():
            return candidate
    raise FileNotFoundError(f"cannot find {CONFIG_NAME}.yaml in {here.parent / 'configs'} or {here / 'configs'}; "
                            "is dmzoo installed with its configs?")


def compose_config(overrides: Sequence[str] = ()) -> Any:
    """Compose ``configs/train.yaml`` with Hydra ``key=value`` overrides into a resolved ``DictConfig``."""
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(config_dir()), version_base=None, job_name="dmzoo"):
        cfg = compose(config_name=CONFIG_NAME, overrides=list(overrides))
    return cfg


@dataclass
class TrainResult:
    """What :func:`train` leaves behind."""

    run_dir: Path
    module: Any
    export_dir: Path | None = None
    metrics: dict[str, Any] = field(default_factory=dict)
    train_time_s: float = 0.0


def _plain(cfg: Any) -> dict[str, Any]:
    from omegaconf import DictConfig, OmegaConf

    if isinstance(cfg, DictConfig):
        cfg = OmegaConf.to_container(cfg, resolve=True)
    if not isinstance(cfg, Mapping):
        raise ValueError(f"a training config must be a mapping, got {type(cfg).__name__}")
    plain = dict(cfg)
    plain.pop("hydra", None)
    for key in ("algo", "net", "diffusion", "task", "trainer"):
        if not isinstance(plain.get(key), Mapping):
            raise ValueError(f"training config lacks the {key!r} section (compose it with compose_config)")
    return plain


# ---------------------------------------------------------------------------------- builders
def build_datamodule(cfg: Mapping[str, Any]) -> Any:
    """The task's ``SequenceDataModule`` with the algorithm's windows and batch size."""
    from dmzoo.data import SequenceDataModule

    algo, task = cfg["algo"], cfg["task"]
    data = dict(task.get("data") or {})
    obs_key, action_key = task.get("obs_key", "obs"), task.get("action_key", "action")
    key_map = {name: key for name, key in (("obs", obs_key), ("action", action_key)) if key != name}
    return SequenceDataModule(task["dataset"], horizon=int(algo["horizon"]), obs_horizon=int(algo["obs_steps"]),
                              action_horizon=int(algo["action_steps"]), batch_size=int(algo["batch_size"]),
                              seed=int(cfg.get("seed", 0)), key_map=key_map or None, data_root=cfg.get("data_root"),
                              **data)


def build_module(cfg: Mapping[str, Any], datamodule: Any | None = None) -> Any:
    """The registered algorithm ``algo.name`` with shapes from the task and normalisers fitted on the data."""
    from dmzoo.algos import build_algorithm
    from dmzoo.envs import get_task

    algo, task = dict(cfg["algo"]), cfg["task"]
    spec = get_task(task["name"])
    if task.get("obs_type", "low_dim") != "low_dim":
        raise ValueError(f"task.obs_type={task.get('obs_type')!r}: the training CLI builds low-dim policies only")
    obs_shape = spec.shape_meta["obs"]["obs"]["shape"] if spec.array_obs else None
    if obs_shape is None or len(obs_shape) != 1:
        raise ValueError(f"task {spec.name!r} has observation {spec.shape_meta['obs']}; expected one flat array")
    trainer_cfg = cfg["trainer"]
    optimizer = dict(algo.get("optimizer") or {})
    if optimizer.get("total_steps") is None:  # the cosine decay spans the whole run unless told otherwise
        optimizer["total_steps"] = int(trainer_cfg.get("max_steps") or 1_000_000)
    params = {
        "obs_dim": int(obs_shape[0]), "action_dim": int(spec.action_shape[0]),
        "horizon": int(algo["horizon"]), "obs_steps": int(algo["obs_steps"]), "action_steps": int(algo["action_steps"]),
        "network": cfg["net"]["name"], "network_params": dict(cfg["net"].get("params") or {}),
        "obs_encoder": dict(algo.get("obs_encoder") or {}), "diffusion": dict(cfg["diffusion"]),
        "sampling": dict(algo.get("sampling") or {}), "optimizer": optimizer,
        "normalizer": algo.get("normalizer", "minmax"), "seed": int(cfg.get("seed", 0)),
    }
    module = build_algorithm(algo["name"], params)
    if datamodule is not None:
        dims = datamodule.dims()
        for key, want in (("obs", params["obs_dim"]), ("action", params["action_dim"])):
            got = dims[key]
            if math.prod(got) != want:
                raise ValueError(f"dataset {datamodule.path} has {key} of per-step shape {got}, but task "
                                 f"{spec.name!r} expects {want} numbers; pick the dataset of this task")
        module.fit_normalizers(datamodule)
    return module


def build_callbacks(cfg: Mapping[str, Any], run_dir: Path) -> list[Any]:
    """EMA, checkpointing and rollout evaluation, as configured (a ``null`` section disables one)."""
    from lightning.pytorch.callbacks import LearningRateMonitor, ModelCheckpoint

    from dmzoo.callbacks import EMA, RolloutEvaluation

    section = dict(cfg.get("callbacks") or {})
    unknown = sorted(set(section) - {"ema", "checkpoint", "rollout"})
    if unknown:
        raise ValueError(f"unknown callbacks {unknown}; expected some of ['checkpoint', 'ema', 'rollout']")
    out: list[Any] = [LearningRateMonitor(logging_interval="step")]
    if section.get("ema") is not None:
        out.append(EMA(**section["ema"]))
    if section.get("rollout") is not None:
        roll = dict(section["rollout"])
        algo = cfg["algo"]
        roll.setdefault("n_obs_steps", int(algo["obs_steps"]))
        roll.setdefault("n_action_steps", int(algo["action_steps"]))
        out.append(RolloutEvaluation(task=cfg["task"]["name"], **roll))
    if section.get("checkpoint") is not None:
        ck = dict(section["checkpoint"])
        out.append(ModelCheckpoint(dirpath=str(run_dir / "checkpoints"), filename="step={step}",
                                   auto_insert_metric_name=False, **ck))
    return out


def build_loggers(cfg: Mapping[str, Any], run_dir: Path) -> list[Any]:
    """CSV and TensorBoard loggers under ``run_dir``; Weights & Biases when ``logger.wandb`` is set."""
    from lightning.pytorch import loggers

    section = dict(cfg.get("logger") or {})
    unknown = sorted(set(section) - {"csv", "tensorboard", "wandb"})
    if unknown:
        raise ValueError(f"unknown loggers {unknown}; expected some of ['csv', 'tensorboard', 'wandb']")
    out: list[Any] = []
    if section.get("csv", True):
        # version=None numbers the folders (csv/version_0, version_1 after a resume, ...): a fixed
        # version would make the CSV writer delete the earlier run's metrics on resume
        out.append(loggers.CSVLogger(str(run_dir), name="csv", version=None))
    if section.get("tensorboard", True):
        out.append(loggers.TensorBoardLogger(str(run_dir), name="tensorboard", version=None, default_hp_metric=False))
    if section.get("wandb"):
        out.append(loggers.WandbLogger(save_dir=str(run_dir), **dict(section["wandb"])))
    return out


def _resume_path(resume: str | None, run_dir: Path) -> str | None:
    if resume in (None, "", "none", "null"):
        return None
    path = run_dir / "checkpoints" / "last.ckpt" if resume == "last" else Path(resume)
    if not path.is_file():
        raise FileNotFoundError(f"cannot resume: checkpoint {path} does not exist")
    return str(path)


def _write_yaml(path: Path, payload: Mapping[str, Any]) -> None:
    import yaml

    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(yaml.safe_dump(dict(payload), sort_keys=False))
    os.replace(tmp, path)


# ---------------------------------------------------------------------------------- training
def train(cfg: Any, run_dir: str | os.PathLike | None = None, resume: str | None = None) -> TrainResult:
    """Train the configured algorithm; returns the module (with EMA weights loaded) and its run folder.

    ``cfg`` is a composed config (:func:`compose_config`) or a plain dict of the same layout.
    ``run_dir`` overrides ``cfg["run_dir"]``; ``resume`` overrides ``cfg["resume"]`` (a checkpoint
    path or ``"last"``). Raises ``ValueError`` / ``FileNotFoundError`` on configuration errors.
    """
    import lightning as L
    import torch

    from dmzoo.algos import save_export

    plain = _plain(cfg)
    # a DDP rank that Lightning re-launched from sys.argv re-composes the config (a new ${now:}); it
    # takes the folder its launcher chose instead
    inherited = os.environ.get(RUN_DIR_ENV) if os.environ.get("LOCAL_RANK", "0") != "0" else None
    run_dir = Path(run_dir if run_dir is not None else inherited or plain.get("run_dir") or "runs/run")
    run_dir = run_dir.expanduser().absolute()
    os.environ[RUN_DIR_ENV] = str(run_dir)
    plain["run_dir"] = str(run_dir)
    resume = resume if resume is not None else plain.get("resume")
    if plain.get("torch_threads"):
        torch.set_num_threads(int(plain["torch_threads"]))  # on shared CPUs fewer threads can be much faster
    L.seed_everything(int(plain.get("seed", 0)), workers=True, verbose=False)

    datamodule = build_datamodule(plain)
    module = build_module(plain, datamodule)
    ckpt_path = _resume_path(resume, run_dir)
    callbacks = build_callbacks(plain, run_dir)
    trainer_cfg = dict(plain["trainer"])
    try:
        trainer = L.Trainer(default_root_dir=str(run_dir), logger=build_loggers(plain, run_dir), callbacks=callbacks,
                            **trainer_cfg)
    except TypeError as err:  # an unknown Trainer argument
        raise ValueError(f"invalid trainer config: {err}") from None
    if trainer.is_global_zero:
        run_dir.mkdir(parents=True, exist_ok=True)
        _write_yaml(run_dir / "config.yaml", plain)

    start = time.perf_counter()
    trainer.fit(module, datamodule=datamodule, ckpt_path=ckpt_path)
    elapsed = time.perf_counter() - start

    ema = next((cb for cb in callbacks if hasattr(cb, "averaged_state_dict")), None)
    state = ema.averaged_state_dict(module) if ema is not None else None
    if state is not None:
        module.load_state_dict(state)  # the returned module carries the weights the export holds
    metrics: dict[str, Any] = {"global_step": int(trainer.global_step), "train_time_s": elapsed,
                               "device": str(module.device), "world_size": int(trainer.world_size)}
    metrics.update({k: float(v) for k, v in trainer.callback_metrics.items() if torch.is_tensor(v) and v.numel() == 1})
    export_dir = None
    if trainer.is_global_zero:
        if plain.get("export", True):
            task = plain["task"]
            export_dir = save_export(module, run_dir / "export", overwrite=True, extra_config={
                "task": task["name"], "dataset": task["dataset"], "train": {
                    "steps": int(trainer.global_step), "seed": int(plain.get("seed", 0)),
                    "ema": plain.get("callbacks", {}).get("ema")}})
        tmp = run_dir / ".metrics.json.tmp"
        tmp.write_text(json.dumps(metrics, indent=2))
        os.replace(tmp, run_dir / "metrics.json")
    return TrainResult(run_dir=run_dir, module=module, export_dir=export_dir, metrics=metrics, train_time_s=elapsed)


# ---------------------------------------------------------------------------------- command line
def _hydra_multirun(argv: list[str]) -> int:
    """``-m`` sweeps go through Hydra's own launcher; each job trains into its sweep sub-folder."""
    import hydra
    from hydra.core.hydra_config import HydraConfig

    @hydra.main(config_path=str(config_dir()), config_name=CONFIG_NAME, version_base=None)
    def job(cfg: Any) -> None:
        train(cfg, run_dir=HydraConfig.get().runtime.output_dir)

    saved = sys.argv
    sys.argv = ["dmzoo train", *argv]
    try:
        job()
    finally:
        sys.argv = saved
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """``dmzoo train [-m] key=value ...``: exit 0 on success, 2 with a one-line message on a config error."""
    args = list(sys.argv[1:] if argv is None else argv)
    if args and args[0] in ("-h", "--help"):
        print("usage: dmzoo train [-m] [key=value ...]   e.g. dmzoo train algo=dp task=pusht trainer.max_steps=1000\n"
              f"config groups: {', '.join(sorted(p.name for p in config_dir().iterdir() if p.is_dir()))}")
        return 0
    from hydra.errors import HydraException
    from omegaconf.errors import OmegaConfBaseException

    try:
        if any(a in ("-m", "--multirun") for a in args):
            return _hydra_multirun(args)
        bad = [a for a in args if "=" not in a]
        if bad:
            raise ValueError(f"arguments must be key=value overrides, got {bad}")
        train(compose_config(args))
    except (ValueError, FileNotFoundError, KeyError, ModuleNotFoundError, HydraException,
            OmegaConfBaseException) as err:
        message = " ".join(str(err).split("\n")[0].split()) or type(err).__name__
        print(f"error: {message}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
