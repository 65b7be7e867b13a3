"""``key=value`` arguments, the one style of every dmzoo sub-command (as in Hydra overrides).

Values are parsed as YAML by OmegaConf's dot-list parser, so ``steps=10`` is an int,
``solvers=[ddpm,ddim]`` a list and ``json=true`` a bool. Every sub-command declares its keys with
defaults; an unknown key is an error naming the known ones (a misspelt option is never ignored).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from omegaconf import OmegaConf

REQUIRED = object()  # marks a key without a default


def parse_overrides(argv: Sequence[str], schema: dict[str, Any], command: str,
                    positional: str | None = None) -> dict[str, Any]:
    """Parse ``argv`` (``key=value`` items) against ``schema`` (key -> default or ``REQUIRED``).

    ``positional`` names the key a single bare first argument fills (``dmzoo zoo pull NAME``).
    """
    items = list(argv)
    if positional is not None and items and "=" not in items[0]:
        items[0] = f"{positional}={items[0]}"
    bad = [a for a in items if "=" not in a or a.startswith("=")]
    if bad:
        raise ValueError(f"{command}: expected key=value arguments, got {bad}; keys: {sorted(schema)}")
    # OmegaConf would read '@' and ':' inside names as YAML; keep names of entries as plain strings
    parsed = OmegaConf.to_container(OmegaConf.from_dotlist([_quote_plain(a) for a in items]), resolve=True)
    unknown = sorted(set(parsed) - set(schema))
    if unknown:
        raise ValueError(f"{command}: unknown option(s) {unknown}; expected some of {sorted(schema)}")
    values = {**schema, **parsed}
    missing = sorted(k for k, v in values.items() if v is REQUIRED)
    if missing:
        raise ValueError(f"{command}: missing required option(s) {missing} (as key=value)")
    return values


def _quote_plain(item: str) -> str:
    key, _, value = item.partition("=")
    if value and value[0] not in "[{'\"" and any(c in value for c in "@:#"):
        value = "'" + value.replace("'", "''") + "'"
    return f"{key}={value}"


def as_list(value: Any, key: str, kind: type) -> list[Any]:
    """A scalar or list option as a list of ``kind`` (``steps=5`` and ``steps=[5]`` are the same)."""
    values = value if isinstance(value, list) else [value]
    try:
        return [kind(v) for v in values]
    except (TypeError, ValueError):
        raise ValueError(f"{key}={value!r}: expected a {kind.__name__} or a list of them") from None
