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
    dmzoo train experiment=dql_hopper_medium_cpu   # offline RL, planners, synthesizers: the same path

Action-chunk policies (``datamodule = "sequence"``) get their windows from ``algo``; every other
algorithm declares its DataModule (``transition`` or ``trajectory``) and takes its constructor
arguments from the ``net`` / ``diffusion`` groups and ``algo.params`` (see :func:`build_module`).
``trainer.max_steps`` counts gradient iterations (batches) for every algorithm.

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
    for key in ("algo", "task", "trainer"):
        if not isinstance(plain.get(key), Mapping):
            raise ValueError(f"training config lacks the {key!r} section (compose it with compose_config)")
    return plain


# ---------------------------------------------------------------------------------- builders
DATAMODULES = ("sequence", "transition", "trajectory")


def _datamodule_kind(algo: Mapping[str, Any]) -> str:
    kind = algo.get("datamodule") or _algorithm_class(algo).datamodule
    if kind not in DATAMODULES:
        raise ValueError(f"algo.datamodule={kind!r}; expected one of {list(DATAMODULES)}")
    return kind


def _algorithm_class(algo: Mapping[str, Any]) -> type:
    from dmzoo.algos.registry import algorithm_class

    if not algo.get("name"):
        raise ValueError("the algo config lacks 'name' (the registered algorithm, e.g. algo=dp)")
    return algorithm_class(str(algo["name"]))


def build_datamodule(cfg: Mapping[str, Any]) -> Any:
    """The algorithm's DataModule (``algo.datamodule``: sequence windows, transitions or trajectory segments)."""
    from dmzoo.data import SequenceDataModule, TrajectoryDataModule, TransitionDataModule

    algo, task = cfg["algo"], cfg["task"]
    kind = _datamodule_kind(algo)
    # task.data first (split, workers, episode cap), then the algorithm's own options (horizon, rewards)
    data = {**dict(task.get("data") or {}), **dict(algo.get("datamodule_params") or {})}
    common = {"batch_size": int(algo["batch_size"]), "seed": int(cfg.get("seed", 0)), "data_root": cfg.get("data_root")}
    if kind == "sequence":
        windows = {"horizon": int(algo["horizon"]), "obs_horizon": int(algo["obs_steps"]),
                   "action_horizon": int(algo["action_steps"])}
        action_key = task.get("action_key", "action")
        if task.get("obs_type", "low_dim") == "image":
            # camera frames stay on disk (read through the chunk cache); the low-dim part is
            # assembled from column slices of store keys, e.g. ["state[:2]"] for PushT's agent position
            image_key = task.get("image_key", "image")
            key_map = {"image": image_key, **({"action": action_key} if action_key != "action" else {})}
            data.setdefault("lazy_keys", [image_key])
            return SequenceDataModule(task["dataset"], obs_keys=("image", "lowdim"), key_map=key_map,
                                      concat_keys={"lowdim": list(task["lowdim_keys"])}, **windows, **common, **data)
        obs_key = task.get("obs_key", "obs")
        key_map = {name: key for name, key in (("obs", obs_key), ("action", action_key)) if key != name}
        return SequenceDataModule(task["dataset"], key_map=key_map or None, **windows, **common, **data)
    cls = TransitionDataModule if kind == "transition" else TrajectoryDataModule
    try:
        return cls(task["dataset"], **common, **data)
    except TypeError as err:  # a misspelt DataModule option
        raise ValueError(f"invalid datamodule options for {cls.__name__}: {err}") from None


def _task_shapes(task: Mapping[str, Any]) -> tuple[Any, int, int]:
    """``(task spec, obs_dim, action_dim)``; for image tasks ``obs_dim`` is the size of the low-dim part."""
    from dmzoo.envs import get_task

    spec = get_task(task["name"])
    obs_type = task.get("obs_type", "low_dim")
    if obs_type not in ("low_dim", "image"):
        raise ValueError(f"task.obs_type={obs_type!r}; expected 'low_dim' or 'image'")
    if obs_type == "image":
        lowdim = [m for m in spec.shape_meta["obs"].values() if m.get("type") == "low_dim"]
        if spec.array_obs or len(lowdim) != 1 or not task.get("lowdim_keys"):
            raise ValueError(f"task {spec.name!r} with obs_type=image needs one camera and one low-dim entry in its "
                             f"observation and task.lowdim_keys naming the store columns; got {spec.shape_meta['obs']}")
        return spec, int(math.prod(lowdim[0]["shape"])), int(spec.action_shape[0])
    obs_shape = spec.shape_meta["obs"]["obs"]["shape"] if spec.array_obs else None
    if obs_shape is None or len(obs_shape) != 1:
        raise ValueError(f"task {spec.name!r} has observation {spec.shape_meta['obs']}; expected one flat array")
    return spec, int(obs_shape[0]), int(spec.action_shape[0])


def _generic_params(cls: type, cfg: Mapping[str, Any], obs_dim: int, action_dim: int) -> dict[str, Any]:
    """Constructor arguments of a non-chunk algorithm: shapes, seed, the net / diffusion groups, ``algo.params``."""
    import inspect

    accepted = inspect.signature(cls.__init__).parameters
    params: dict[str, Any] = {"obs_dim": obs_dim, "action_dim": action_dim, "seed": int(cfg.get("seed", 0))}
    net = cfg.get("net")
    if net and "network" in accepted:
        params["network"] = net["name"]
        params["network_params"] = dict(net.get("params") or {})
    if cfg.get("diffusion") and "diffusion" in accepted:
        params["diffusion"] = dict(cfg["diffusion"])
    params.update(dict(cfg["algo"].get("params") or {}))
    return params


def build_module(cfg: Mapping[str, Any], datamodule: Any | None = None) -> Any:
    """The registered algorithm ``algo.name`` with shapes from the task and normalisers fitted on the data.

    Action-chunk policies (``datamodule: sequence``) take their horizons and sampling options from
    the algo section; every other algorithm takes ``obs_dim``, ``action_dim``, ``seed``, the net and
    diffusion groups (when its constructor has ``network`` / ``diffusion`` parameters) and
    ``algo.params``. ``optimizer.total_steps`` defaults to ``trainer.max_steps`` (gradient iterations).
    """
    from dmzoo.algos import build_algorithm

    algo, task = dict(cfg["algo"]), cfg["task"]
    spec, obs_dim, action_dim = _task_shapes(task)
    max_steps = int(cfg["trainer"].get("max_steps") or 1_000_000)
    if _datamodule_kind(algo) == "sequence":
        if not cfg.get("net"):
            raise ValueError(f"algo {algo['name']!r} needs a network: pass net=NAME (configs/net/)")
        params = {
            "obs_dim": obs_dim, "action_dim": action_dim,
            "horizon": int(algo["horizon"]), "obs_steps": int(algo["obs_steps"]),
            "action_steps": int(algo["action_steps"]),
            "network": cfg["net"]["name"], "network_params": dict(cfg["net"].get("params") or {}),
            "obs_encoder": dict(algo.get("obs_encoder") or {}), "obs_type": task.get("obs_type", "low_dim"),
            "diffusion": dict(cfg.get("diffusion") or {}),
            "sampling": dict(algo.get("sampling") or {}), "optimizer": dict(algo.get("optimizer") or {}),
            "normalizer": algo.get("normalizer", "minmax"), "relative_action": algo.get("relative_action"),
            "seed": int(cfg.get("seed", 0)),
        }
    else:
        params = _generic_params(_algorithm_class(algo), cfg, obs_dim, action_dim)
        params["optimizer"] = dict(params.get("optimizer") or {})
    if params["optimizer"].get("total_steps") is None:  # the cosine decay spans the whole run unless told otherwise
        params["optimizer"]["total_steps"] = max_steps
    module = build_algorithm(algo["name"], params)
    if datamodule is not None:
        datamodule.setup("fit")
        dims = datamodule.dims()
        obs_name = "lowdim" if task.get("obs_type") == "image" else "obs"
        for key, want in ((obs_name, obs_dim), ("action", action_dim)):
            got = dims[key]
            if math.prod(got) != want:
                raise ValueError(f"dataset {datamodule.path} has {key} of per-step shape {got}, but task "
                                 f"{spec.name!r} expects {want} numbers; pick the dataset of this task")
        if obs_name == "lowdim":
            module.fit_normalizers(datamodule, obs_key="lowdim")
        else:
            module.fit_normalizers(datamodule)
    return module


def optimizer_steps_per_batch(module: Any) -> int:
    """Optimizer steps per gradient iteration: Lightning's ``global_step`` counts each of them."""
    groups = getattr(module, "optimizer_groups", None)
    return len(groups()) if callable(groups) else 1


def build_callbacks(cfg: Mapping[str, Any], run_dir: Path, module: Any | None = None) -> list[Any]:
    """EMA, checkpointing, rollout evaluation and zoo pushes, as configured (a ``null`` section disables one).

    Step counts in the config are gradient iterations (batches); for a module with several
    optimizers they are converted to Lightning's ``global_step``, which counts each optimizer step.
    A module that keeps its own EMA copies (``weight_averaging = "internal"``) gets no EMA callback.
    """
    from lightning.pytorch.callbacks import LearningRateMonitor, ModelCheckpoint

    from dmzoo.callbacks import EMA, RolloutEvaluation
    from dmzoo.callbacks.zoo_push import ZooPush

    section = dict(cfg.get("callbacks") or {})
    known = ["checkpoint", "ema", "rollout", "zoo_push"]
    unknown = sorted(set(section) - set(known))
    if unknown:
        raise ValueError(f"unknown callbacks {unknown}; expected some of {known}")
    per_batch = optimizer_steps_per_batch(module) if module is not None else 1
    internal_ema = getattr(module, "weight_averaging", "callback") == "internal"

    def scaled(options: dict[str, Any], key: str) -> dict[str, Any]:
        if options.get(key) is not None:
            options[key] = int(options[key]) * per_batch
        return options

    out: list[Any] = [LearningRateMonitor(logging_interval="step")]
    if section.get("ema") is not None and not internal_ema:
        out.append(EMA(**section["ema"]))
    acts = module is None or callable(getattr(module, "make_agent", None))
    if section.get("rollout") is not None and not acts:  # a synthesizer: nothing to roll out
        print(f"note: {type(module).__name__} does not act in an environment; rollout evaluation is skipped",
              file=sys.stderr)
    if section.get("rollout") is not None and acts:
        roll = scaled(dict(section["rollout"]), "every_n_steps")
        algo = cfg["algo"]
        if "obs_steps" in algo:  # chunk policies; other agents say it themselves (or take raw observations)
            roll.setdefault("n_obs_steps", int(algo["obs_steps"]))
            roll.setdefault("n_action_steps", int(algo["action_steps"]))
        out.append(RolloutEvaluation(task=cfg["task"]["name"], **roll))
    if section.get("zoo_push") is not None:  # after the rollout callback: the card gets its latest score
        push = scaled(dict(section["zoo_push"]), "every_n_steps")
        push.setdefault("task", cfg["task"]["name"])
        push.setdefault("dataset", str(cfg["task"]["dataset"]))
        out.append(ZooPush(**push))
    if section.get("checkpoint") is not None:
        ck = scaled(dict(section["checkpoint"]), "every_n_train_steps")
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
    callbacks = build_callbacks(plain, run_dir, module)
    trainer_cfg = dict(plain["trainer"])
    per_batch = optimizer_steps_per_batch(module)
    if trainer_cfg.get("max_steps") not in (None, -1) and per_batch > 1:
        trainer_cfg["max_steps"] = int(trainer_cfg["max_steps"]) * per_batch  # config counts batches
    if per_batch > 1 and str(trainer_cfg.get("strategy", "auto")).startswith("ddp"):
        from dmzoo.algos.offline_rl import ddp_strategy

        launch = {"ddp": "popen", "ddp_spawn": "spawn", "ddp_fork": "fork"}.get(str(trainer_cfg["strategy"]))
        if launch is None:
            raise ValueError(f"trainer.strategy={trainer_cfg['strategy']!r}: a module with several optimizers "
                             "trains under 'ddp', 'ddp_spawn' or 'ddp_fork'")
        trainer_cfg["strategy"] = ddp_strategy(launch)  # several backward passes per batch need unused-parameter search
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
    metrics: dict[str, Any] = {"global_step": int(trainer.global_step),
                               "gradient_steps": int(trainer.global_step) // per_batch, "train_time_s": elapsed,
                               "device": str(module.device), "world_size": int(trainer.world_size)}
    metrics.update({k: float(v) for k, v in trainer.callback_metrics.items() if torch.is_tensor(v) and v.numel() == 1})
    export_dir = None
    if trainer.is_global_zero:
        if plain.get("export", True):
            task = plain["task"]
            export_dir = save_export(module, run_dir / "export", overwrite=True, extra_config={
                "task": task["name"], "dataset": task["dataset"], "train": {
                    "steps": int(trainer.global_step) // per_batch, "seed": int(plain.get("seed", 0)),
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
