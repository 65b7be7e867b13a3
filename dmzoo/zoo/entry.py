"""What a zoo entry folder may hold, and the checks every loaded entry passes.

An entry is ``config.yaml`` + ``model.safetensors`` + ``README.md`` (the model card), optionally
``metrics.json``. The card's front matter lists the sha256 of every other file; an entry is only
loaded after every listed file matches and no file outside the allowed set is present, so a
pickle (``*.ckpt``, ``*.bin``, ``*.pt``) or any other stray file makes the entry unloadable rather
than silently ignored. The card cannot list its own checksum; it is only ever parsed as YAML.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

from dmzoo.algos.export import CONFIG_NAME, WEIGHTS_NAME

CARD_NAME = "README.md"
METRICS_NAME = "metrics.json"
REQUIRED_FILES = (CONFIG_NAME, WEIGHTS_NAME, CARD_NAME)
OPTIONAL_FILES = (METRICS_NAME,)
ALLOWED_FILES = REQUIRED_FILES + OPTIONAL_FILES
# Files a Hub repository carries for itself; they are never read and never downloaded.
HUB_BOOKKEEPING = (".gitattributes",)


class ChecksumError(ValueError):
    """A file of an entry does not match the sha256 its card records."""


def sha256_file(path: str | os.PathLike) -> str:
    """Hex sha256 of a file, read in 1 MiB blocks."""
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def file_hashes(folder: str | os.PathLike) -> dict[str, str]:
    """sha256 of every allowed file of ``folder`` except the card (which records them)."""
    folder = Path(folder)
    return {name: sha256_file(folder / name) for name in ALLOWED_FILES
            if name != CARD_NAME and (folder / name).is_file()}


def check_file_names(names: list[str] | set[str], where: str) -> None:
    """Refuse a listing with a missing required file or any file outside the allowed set."""
    names = set(names) - set(HUB_BOOKKEEPING)
    unknown = sorted(names - set(ALLOWED_FILES))
    if unknown:
        raise ValueError(f"{where} holds files a dmzoo entry may not contain: {unknown}; an entry holds only "
                         f"{list(ALLOWED_FILES)} (pickles and code are never loaded)")
    missing = [n for n in REQUIRED_FILES if n not in names]
    if missing:
        raise FileNotFoundError(f"{where} is not a complete dmzoo entry: missing {missing}")


def verify_entry(folder: str | os.PathLike, expected: dict[str, str]) -> None:
    """Check the files of ``folder`` against ``expected`` (name -> sha256, from the card).

    Raises ``ValueError`` for unknown files, ``FileNotFoundError`` for missing ones and
    :class:`ChecksumError` naming the file whose bytes changed.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"zoo entry {folder} does not exist")
    present = [p.name for p in folder.iterdir()]
    dirs = [p.name for p in folder.iterdir() if p.is_dir()]
    if dirs:
        raise ValueError(f"{folder} holds sub-folders {sorted(dirs)}; a dmzoo entry is a flat folder")
    check_file_names(present, str(folder))
    for name in present:
        if name in (CARD_NAME, *HUB_BOOKKEEPING):
            continue
        if name not in expected:
            raise ValueError(f"{folder / name} has no sha256 in the model card; refusing an unverifiable file")
    for name, digest in expected.items():
        if name not in ALLOWED_FILES or name == CARD_NAME:
            raise ValueError(f"model card of {folder} lists {name!r}, which is not a file an entry may hold")
        path = folder / name
        if not path.is_file():
            raise FileNotFoundError(f"{path} is listed in the model card but missing")
        actual = sha256_file(path)
        if actual != digest:
            raise ChecksumError(f"checksum mismatch for {path}: the card records sha256 {digest}, the file has "
                                f"{actual}; the entry is corrupt or was altered, pull it again")
