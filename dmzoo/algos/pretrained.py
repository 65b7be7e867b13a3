"""Pretrained pieces several algorithms share, trained by their own command and loaded by path or zoo name.

* ``iql_critic`` (:class:`PretrainedIQLCritic`): IQL's twin Q (with targets) and expectile V on a
  transition dataset; IDQL, SfBC and QGPO take it through ``pretrained_critic: PATH|NAME``.
* ``inverse_dynamics`` (:class:`PretrainedInverseDynamics`): ``a = I(s, s')`` (Decision Diffuser
  style planners recover actions from planned states with it).

Train one (``key=value`` arguments; values are YAML)::

    DMZOO_DATA_DIR=<datasets> python -m dmzoo.algos.pretrained iql_critic dataset=hopper_medium_replay \
        steps=20000 out=runs/iql-critic-hopper-medium-replay
    python -m dmzoo.algos.pretrained inverse_dynamics dataset=hopper_medium steps=20000 out=runs/invdyn

``out`` becomes an export folder (``config.yaml`` + ``model.safetensors``, written atomically);
:func:`load_pretrained` reads it back from that path or from a zoo entry name (local zoo, then the
shipped ``zoo_cards/``). Observation normaliser statistics are part of the weights.
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F
import yaml
from torch import nn

from dmzoo.nn import InverseDynamics

from .export import CONFIG_NAME, load_export, read_config, save_export
from .iql_critic import IQLCriticMixin
from .offline_rl import OfflineRLPolicy
from .registry import register_algorithm

KINDS = ("iql_critic", "inverse_dynamics")

if __name__ == "__main__":
    # `python -m dmzoo.algos.pretrained`: run the package's copy of this module, so that its classes are
    # the ones registered (defining them here too would register every name twice)
    from dmzoo.algos.pretrained import main as _package_main

    sys.exit(_package_main())


class _NotAPolicy:
    """Pretrained pieces are parts of policies, not policies: rollouts of them are an error."""

    def _not_a_policy(self) -> ValueError:
        return ValueError(f"{type(self).__name__} is a pretrained component, not a policy; load it into an "
                          f"algorithm (e.g. pretrained_critic=...) instead of evaluating it")

    def sample_actions(self, obs: torch.Tensor, generator: torch.Generator | None = None,
                       **sampling: Any) -> torch.Tensor:
        raise self._not_a_policy()

    def make_agent(self, seed: int = 0, **sampling: Any) -> Any:
        raise self._not_a_policy()


@register_algorithm("iql_critic")
class PretrainedIQLCritic(_NotAPolicy, IQLCriticMixin, OfflineRLPolicy):
    """IQL's critic alone (see :mod:`dmzoo.algos.iql_critic`): value step, then Q step, per batch.

    Args:
        critic: twin-Q / V width options (``hidden_dim``, ``n_layers``, ``act``, ``layer_norm``).
        iql_tau: the expectile of the value fit; tau: Polyak rate of the target twin.
        discount / optimizer / seed: as :class:`~dmzoo.algos.offline_rl.OfflineRLPolicy`.
    """

    def __init__(self, obs_dim: int, action_dim: int, critic: Mapping[str, Any] | None = None,
                 iql_tau: float = 0.7, tau: float = 0.005, discount: float = 0.99,
                 optimizer: Mapping[str, Any] | None = None, seed: int = 0) -> None:
        super().__init__(obs_dim, action_dim, discount=discount, optimizer=optimizer, seed=seed)
        self.init_iql_critic(critic, iql_tau, tau)
        self.save_hyperparameters(self.config_params())

    def config_params(self) -> dict[str, Any]:
        base = {k: v for k, v in super().config_params().items() if k != "sampling"}
        iql = {k: v for k, v in self.iql_config().items() if k not in ("pretrained_critic", "freeze_critic")}
        return {**base, **iql}

    def optimizer_groups(self) -> dict[str, Iterable[nn.Parameter]]:
        return self.iql_optimizer_groups()

    def update(self, batch: Mapping[str, torch.Tensor], generator: torch.Generator) -> dict[str, torch.Tensor]:
        obs_n, next_obs_n = self.normalize_obs(batch["obs"]), self.normalize_obs(batch["next_obs"])
        logs = self.iql_update(self.optimizer_by_name(), self.optimizer_groups(), obs_n, batch["action"].float(),
                               batch["reward"].reshape(-1), batch["terminal"].reshape(-1), next_obs_n)
        self.update_slow_copies()
        return logs

    def update_slow_copies(self) -> None:
        self.update_critic_targets()


@register_algorithm("inverse_dynamics")
class PretrainedInverseDynamics(_NotAPolicy, OfflineRLPolicy):
    """``a = I(s, s')`` fitted by mean squared error on dataset transitions (normalised observations).

    Args:
        hidden_dim / n_layers / act / dropout: the MLP (:class:`~dmzoo.nn.InverseDynamics`).
        tanh_output: bound predictions to ``[-1, 1]`` (MuJoCo's action box).
        optimizer / seed: as :class:`~dmzoo.algos.offline_rl.OfflineRLPolicy`.
    """

    def __init__(self, obs_dim: int, action_dim: int, hidden_dim: int = 256, n_layers: int = 2, act: str = "relu",
                 dropout: float = 0.0, tanh_output: bool = True, optimizer: Mapping[str, Any] | None = None,
                 seed: int = 0) -> None:
        super().__init__(obs_dim, action_dim, optimizer=optimizer, seed=seed)
        self.net_params = {"hidden_dim": int(hidden_dim), "n_layers": int(n_layers), "act": str(act),
                           "dropout": float(dropout), "tanh_output": bool(tanh_output)}
        self.save_hyperparameters(self.config_params())
        self.model = InverseDynamics(obs_dim, action_dim, **self.net_params)

    def config_params(self) -> dict[str, Any]:
        base = {k: v for k, v in super().config_params().items() if k not in ("sampling", "discount")}
        return {**base, **self.net_params}

    def optimizer_groups(self) -> dict[str, Iterable[nn.Parameter]]:
        return {"model": list(self.model.parameters())}

    def update(self, batch: Mapping[str, torch.Tensor], generator: torch.Generator) -> dict[str, torch.Tensor]:
        pred = self.model(self.normalize_obs(batch["obs"]), self.normalize_obs(batch["next_obs"]))
        loss = F.mse_loss(pred, batch["action"].float())
        self.step_optimizer(self.optimizer_by_name()["model"], loss, self.optimizer_groups()["model"])
        return {"invdyn_loss": loss.detach()}

    @torch.no_grad()
    def predict(self, obs: Any, next_obs: Any) -> torch.Tensor:
        """Actions ``(B, action_dim)`` that move raw observations ``obs`` to ``next_obs``."""
        return self.model(self.normalize_obs(self._as_obs(obs)), self.normalize_obs(self._as_obs(next_obs)))


CLASSES: dict[str, type] = {"iql_critic": PretrainedIQLCritic, "inverse_dynamics": PretrainedInverseDynamics}


def load_pretrained(source: str | os.PathLike, kind: str | None = None, map_location: str = "cpu") -> Any:
    """A pretrained piece from an export folder or a zoo entry name, in eval mode.

    ``kind`` (``"iql_critic"`` / ``"inverse_dynamics"``), when given, must match what the folder holds.
    """
    if kind is not None and kind not in KINDS:
        raise ValueError(f"kind must be one of {KINDS} or None, got {kind!r}")
    path = Path(os.fspath(source)).expanduser()
    if (path / CONFIG_NAME).is_file():
        module = load_export(path, map_location=map_location)
    elif path.exists():
        raise FileNotFoundError(f"{path} holds no {CONFIG_NAME}; pass the folder written by "
                                f"`python -m dmzoo.algos.pretrained {kind or 'KIND'} ... out={path}`")
    else:
        # Not a folder: a zoo entry name. The zoo sits above the algorithms (it loads them), so it is
        # imported here, only when a name is given.
        from dmzoo.zoo.api import load as zoo_load

        module = zoo_load(os.fspath(source), map_location=map_location)
    wanted = CLASSES[kind] if kind is not None else tuple(CLASSES.values())
    if not isinstance(module, wanted):
        raise ValueError(f"{source} holds a {type(module).__name__} ({getattr(module, 'algorithm_name', '?')}), "
                         f"expected {kind or ' or '.join(KINDS)}")
    return module


# ---------------------------------------------------------------------- command line
COMMAND_DEFAULTS: dict[str, Any] = {
    "dataset": None, "out": None, "steps": 20_000, "batch_size": 256, "seed": 0, "lr": 3e-4,
    "schedule": "cosine", "reward_normalization": "returns_range", "threads": 1, "data_root": None,
    "log_every": 1000, "overwrite": False,
}
MODEL_OPTIONS: dict[str, dict[str, Any]] = {
    "iql_critic": {"hidden_dim": 256, "n_layers": 2, "act": "relu", "layer_norm": False, "iql_tau": 0.7,
                   "tau": 0.005, "discount": 0.99},
    "inverse_dynamics": {"hidden_dim": 256, "n_layers": 2, "act": "relu", "dropout": 0.0, "tanh_output": True},
}


def parse_arguments(argv: list[str]) -> tuple[str, dict[str, Any]]:
    """``KIND key=value ...`` -> ``(kind, options)``; unknown keys and missing ``dataset``/``out`` are errors."""
    if not argv or argv[0] not in KINDS:
        raise ValueError(f"first argument must be one of {KINDS}, got {argv[:1]}")
    kind, defaults = argv[0], {**COMMAND_DEFAULTS, **MODEL_OPTIONS[argv[0]]}
    opts = dict(defaults)
    for item in argv[1:]:
        key, sep, raw = item.partition("=")
        if not sep or not key:
            raise ValueError(f"arguments are key=value, got {item!r}")
        if key not in defaults:
            raise ValueError(f"unknown option {key!r} for {kind}; expected some of {sorted(defaults)}")
        opts[key] = yaml.safe_load(raw) if raw else None
    for required in ("dataset", "out"):
        if not opts[required]:
            raise ValueError(f"{kind} needs {required}=...")
    if int(opts["steps"]) < 1:
        raise ValueError(f"steps must be >= 1, got {opts['steps']}")
    return kind, opts


def build_module(kind: str, opts: Mapping[str, Any], obs_dim: int, action_dim: int) -> OfflineRLPolicy:
    """The module of ``kind`` with the command's options (``steps`` sets the cosine schedule's length)."""
    optimizer = {"lr": float(opts["lr"]), "schedule": str(opts["schedule"]), "total_steps": int(opts["steps"])}
    if kind == "iql_critic":
        critic = {k: opts[k] for k in ("hidden_dim", "n_layers", "act", "layer_norm")}
        return PretrainedIQLCritic(obs_dim, action_dim, critic=critic, iql_tau=float(opts["iql_tau"]),
                                   tau=float(opts["tau"]), discount=float(opts["discount"]), optimizer=optimizer,
                                   seed=int(opts["seed"]))
    return PretrainedInverseDynamics(obs_dim, action_dim, hidden_dim=int(opts["hidden_dim"]),
                                     n_layers=int(opts["n_layers"]), act=str(opts["act"]),
                                     dropout=float(opts["dropout"]), tanh_output=bool(opts["tanh_output"]),
                                     optimizer=optimizer, seed=int(opts["seed"]))


def train_pretrained(kind: str, opts: Mapping[str, Any]) -> Path:
    """Train ``kind`` on ``opts['dataset']`` for ``opts['steps']`` gradient iterations; export to ``opts['out']``."""
    import lightning as L

    from dmzoo.data.datamodule import TransitionDataModule

    out = Path(os.fspath(opts["out"])).expanduser()
    if out.exists() and not opts["overwrite"]:
        raise FileExistsError(f"{out} exists; pass overwrite=true to replace it")
    torch.set_num_threads(int(opts["threads"]))
    dm = TransitionDataModule(opts["dataset"], batch_size=int(opts["batch_size"]), seed=int(opts["seed"]),
                              reward_normalization=opts["reward_normalization"], data_root=opts["data_root"])
    dm.setup("fit")
    dims = dm.dims()
    L.seed_everything(int(opts["seed"]), workers=True, verbose=False)
    module = build_module(kind, opts, int(dims["obs"][0]), int(dims["action"][0]))
    module.fit_normalizers(dm)
    n_opt = len(module.optimizer_groups())
    trainer = L.Trainer(accelerator="cpu", devices=1, max_steps=int(opts["steps"]) * n_opt, max_epochs=-1,
                        logger=False, enable_checkpointing=False, enable_progress_bar=False,
                        enable_model_summary=False, num_sanity_val_steps=0, limit_val_batches=0,
                        callbacks=[_progress_callback(int(opts["log_every"]))])
    t0 = time.perf_counter()
    trainer.fit(module, datamodule=dm)
    extra = {"pretrained": {"kind": kind, "dataset": str(opts["dataset"]), "steps": int(module.updates),
                            "train_wall_s": round(time.perf_counter() - t0, 1)}}
    return save_export(module.cpu(), out, extra_config=extra, overwrite=bool(opts["overwrite"]))


def _progress_callback(every: int) -> Any:
    """Prints the logged losses every ``every`` gradient iterations."""
    from lightning.pytorch.callbacks import Callback

    class Progress(Callback):
        def on_train_batch_end(self, trainer: Any, pl_module: Any, *args: Any) -> None:
            n = int(pl_module.updates)
            if every > 0 and n % every == 0:
                logs = {k.split("/")[-1]: round(float(v), 4) for k, v in trainer.callback_metrics.items()}
                print(f"[{n}] {logs}", flush=True)

    return Progress()


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if not argv or argv[0] in ("-h", "--help"):
        print(__doc__)
        return 0
    try:
        kind, opts = parse_arguments(argv)
        out = train_pretrained(kind, opts)
    except (ValueError, FileNotFoundError, FileExistsError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(f"wrote {out} ({read_config(out)['algorithm']})")
    return 0

