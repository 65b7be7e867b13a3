"""Find and load a trained model from an export folder or a training run folder (never by unpickling)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from .export import CONFIG_NAME, load_export, read_config


def resolve_export(source: str | os.PathLike) -> Path:
    """The export folder of ``source``: itself if it holds ``config.yaml`` with ``algorithm``, else ``source/export``."""
    path = Path(source).expanduser()
    if not path.exists():
        raise FileNotFoundError(f"model {path} does not exist; pass a run folder or an export folder "
                                f"(config.yaml + model.safetensors)")
    if (path / CONFIG_NAME).is_file():
        try:
            read_config(path)
            return path
        except ValueError:
            pass  # a run folder's config.yaml is a training config, not an export config
    if (path / "export" / CONFIG_NAME).is_file():
        return path / "export"
    raise FileNotFoundError(f"{path} holds no exported model (looked for {path / CONFIG_NAME} and "
                            f"{path / 'export' / CONFIG_NAME}); a run writes export/ when training ends")


def load_model(source: str | os.PathLike, map_location: str = "cpu") -> tuple[Any, dict[str, Any]]:
    """``(module, export config)`` of a run folder or an export folder; the module is in eval mode."""
    folder = resolve_export(source)
    return load_export(folder, map_location=map_location), read_config(folder)
