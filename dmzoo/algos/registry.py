"""Registry of algorithm classes, so a checkpoint's ``config.yaml`` names its class without pickles.

An algorithm registers under a short name (``@register_algorithm("dp")``); its constructor takes
only plain YAML values (numbers, strings, lists, dicts), which is what makes ``config.yaml`` enough
to rebuild it. Nothing from a downloaded file is imported or executed: only registered classes can
be built.
"""

from __future__ import annotations

from typing import Any, Callable

ALGORITHMS: dict[str, type] = {}


def register_algorithm(name: str) -> Callable[[type], type]:
    """Class decorator: make ``cls`` buildable from a config under ``name``."""

    def wrap(cls: type) -> type:
        if name in ALGORITHMS and ALGORITHMS[name] is not cls:
            raise ValueError(f"algorithm name {name!r} is already registered by {ALGORITHMS[name].__qualname__}")
        ALGORITHMS[name] = cls
        cls.algorithm_name = name
        return cls

    return wrap


def algorithm_class(name: str) -> type:
    _load_builtin()
    if name not in ALGORITHMS:
        raise ValueError(f"unknown algorithm {name!r}; registered: {sorted(ALGORITHMS)}")
    return ALGORITHMS[name]


def build_algorithm(name: str, params: dict[str, Any]) -> Any:
    """Instantiate the registered algorithm ``name`` with keyword ``params``; unknown keys are an error."""
    cls = algorithm_class(name)
    try:
        return cls(**params)
    except TypeError as err:  # a misspelt or missing constructor argument
        raise ValueError(f"cannot build algorithm {name!r} from its config: {err}") from None


def _load_builtin() -> None:
    """Import the algorithm modules shipped with dmzoo so their decorators run."""
    import importlib
    import pkgutil

    import dmzoo.algos as pkg

    for info in pkgutil.iter_modules(pkg.__path__):
        if info.name not in ("registry", "export", "base", "networks"):
            importlib.import_module(f"dmzoo.algos.{info.name}")
