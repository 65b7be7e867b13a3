"""Export an algorithm as ``config.yaml`` + ``model.safetensors`` and rebuild it from them (no pickle).

``config.yaml`` holds ``format_version``, the ``dmzoo_version`` that wrote it, the registered
``algorithm`` name, and the constructor ``params``; ``model.safetensors`` holds the weights (EMA
weights when the caller passes them) plus every buffer, normaliser statistics included, so the
folder is self-contained. Writes go to a temporary folder that is renamed into place.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path
from typing import Any

import torch
import yaml
from safetensors.torch import load_file, save_file

import dmzoo

from .registry import algorithm_class, build_algorithm

FORMAT_VERSION = 1
CONFIG_NAME, WEIGHTS_NAME = "config.yaml", "model.safetensors"


def export_config(module: Any) -> dict[str, Any]:
    """The config that rebuilds ``module``: it must be registered and expose ``config_params()``."""
    name = getattr(module, "algorithm_name", None)
    if name is None:
        raise ValueError(f"{type(module).__name__} is not a registered algorithm; decorate it with @register_algorithm")
    return {"format_version": FORMAT_VERSION, "dmzoo_version": dmzoo.__version__, "algorithm": name,
            "params": module.config_params()}


def save_export(module: Any, folder: str | os.PathLike, state_dict: dict[str, torch.Tensor] | None = None,
                extra_config: dict[str, Any] | None = None, overwrite: bool = False) -> Path:
    """Write ``folder`` atomically; ``state_dict`` defaults to the module's own (pass the EMA one)."""
    folder = Path(folder)
    if folder.exists() and not overwrite:
        raise FileExistsError(f"{folder} exists; pass overwrite=True to replace it")
    config = export_config(module)
    if extra_config:
        config.update(extra_config)
    state = module.state_dict() if state_dict is None else state_dict
    # safetensors needs contiguous tensors that do not share memory
    tensors = {k: v.detach().to("cpu").contiguous().clone() for k, v in state.items()}
    folder.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{folder.name}.", dir=folder.parent))
    try:
        (tmp / CONFIG_NAME).write_text(yaml.safe_dump(config, sort_keys=False))
        save_file(tensors, str(tmp / WEIGHTS_NAME), metadata={"format_version": str(FORMAT_VERSION)})
        if folder.exists():
            shutil.rmtree(folder)
        os.replace(tmp, folder)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return folder


def read_config(folder: str | os.PathLike) -> dict[str, Any]:
    path = Path(folder) / CONFIG_NAME
    if not path.is_file():
        raise FileNotFoundError(f"{path} not found: an exported model folder holds {CONFIG_NAME} and {WEIGHTS_NAME}")
    config = yaml.safe_load(path.read_text())
    if not isinstance(config, dict) or "algorithm" not in config or "params" not in config:
        raise ValueError(f"{path} is not a dmzoo model config (needs 'algorithm' and 'params')")
    version = config.get("format_version")
    if version != FORMAT_VERSION:
        raise ValueError(f"{path} has format_version {version!r}; this dmzoo {dmzoo.__version__} reads format "
                         f"{FORMAT_VERSION}; install the dmzoo version that wrote it ({config.get('dmzoo_version')})")
    return config


def load_export(folder: str | os.PathLike, map_location: str | torch.device = "cpu") -> Any:
    """Rebuild the algorithm from ``config.yaml`` and load ``model.safetensors`` into it (strictly)."""
    folder = Path(folder)
    config = read_config(folder)
    algorithm_class(config["algorithm"])  # clear error for an unknown name before building
    module = build_algorithm(config["algorithm"], config["params"])
    weights = folder / WEIGHTS_NAME
    if not weights.is_file():
        raise FileNotFoundError(f"{weights} not found")
    state = load_file(str(weights), device=str(map_location))
    missing, unexpected = module.load_state_dict(state, strict=False)
    if missing or unexpected:
        raise ValueError(f"{weights} does not fit {config['algorithm']!r}: missing {sorted(missing)[:5]}, "
                         f"unexpected {sorted(unexpected)[:5]}")
    return module.to(map_location).eval()
