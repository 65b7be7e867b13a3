"""Name -> class registries, so configs pick networks by name (the paper's names or the class names).

Lookup ignores case and the characters ``_`` and ``-``, so ``"Chi_UNet1d"``, ``"ChiUNet1d"`` and
``"chi-unet1d"`` name the same class. Keyword arguments go to the constructor unchanged; a misspelt
one is an error naming the accepted arguments, never silently dropped.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from typing import Any, TypeVar

from torch import nn

T = TypeVar("T", bound=type)


def _key(name: str) -> str:
    return name.lower().replace("_", "").replace("-", "")


class Registry:
    """A registry of ``nn.Module`` classes of one kind (denoisers, condition encoders, ...)."""

    def __init__(self, kind: str) -> None:
        self.kind = kind
        self._classes: dict[str, type] = {}
        self._names: dict[type, list[str]] = {}

    def register(self, *aliases: str) -> Callable[[T], T]:
        """Class decorator: register under the class name and every alias."""

        def decorator(cls: T) -> T:
            for name in (cls.__name__, *aliases):
                key = _key(name)
                if key in self._classes and self._classes[key] is not cls:
                    raise ValueError(f"{self.kind} name {name!r} is already taken by {self._classes[key].__name__}")
                self._classes[key] = cls
                names = self._names.setdefault(cls, [])
                if name not in names:
                    names.append(name)
            return cls

        return decorator

    def get(self, name: str) -> type:
        """The class registered under ``name``."""
        try:
            return self._classes[_key(name)]
        except KeyError:
            raise ValueError(f"unknown {self.kind} {name!r}; known: {self.names()}") from None

    def build(self, name: str, **kwargs: Any) -> nn.Module:
        """Instantiate the class registered under ``name`` with ``kwargs``."""
        cls = self.get(name)
        params = inspect.signature(cls.__init__).parameters
        unknown = sorted(set(kwargs) - set(params) - {"self"})
        if unknown:
            accepted = [p for p in params if p != "self"]
            raise ValueError(f"{cls.__name__} got unknown argument(s) {unknown}; accepted: {accepted}")
        return cls(**kwargs)

    def names(self) -> list[str]:
        """Every registered name (class names and aliases)."""
        return sorted(n for names in self._names.values() for n in names)

    def classes(self) -> list[type]:
        """Every registered class, in registration order."""
        return list(self._names)


DENOISERS = Registry("denoiser")
CONDITION_ENCODERS = Registry("condition encoder")
CLASSIFIERS = Registry("classifier")


def build_denoiser(name: str, **kwargs: Any) -> nn.Module:
    """Build a denoiser by name, e.g. ``build_denoiser("Chi_UNet1d", x_dim=10, cond_dim=38)``."""
    return DENOISERS.build(name, **kwargs)


def build_condition_encoder(name: str, **kwargs: Any) -> nn.Module:
    """Build a condition encoder by name, e.g. ``build_condition_encoder("mlp", in_dim=17, embed_dim=64)``."""
    return CONDITION_ENCODERS.build(name, **kwargs)


def build_classifier(name: str, **kwargs: Any) -> nn.Module:
    """Build a classifier / value head by name, e.g. ``build_classifier("HalfJannerUNet1d", ...)``."""
    return CLASSIFIERS.build(name, **kwargs)
