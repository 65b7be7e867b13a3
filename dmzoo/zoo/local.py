"""The local zoo: a folder of entries with immutable revisions, needing no network or account.

Layout under the root (``$DMZOO_HOME/zoo``, default ``~/.cache/dmzoo/zoo``)::

    <name>/revisions/<rev>/{config.yaml, model.safetensors, README.md[, metrics.json]}
    <name>/refs/main          the revision id ``name`` resolves to (the latest push)
    <name>/refs/<tag>         optional named tags
    <name>/history            one revision id per line, in push order

A revision id is the first 12 hex digits of the sha256 over the entry's file hashes, so pushing the
same files twice gives the same revision. A revision folder never changes once it exists, so
``name@rev`` keeps loading after newer pushes. A push copies into a hidden temporary folder,
verifies it, renames it into ``revisions/`` and only then moves ``refs/main`` (a rename too): an
interrupted push leaves the previous revision current and no half entry visible.

The entries shipped with the project (``zoo_cards/``: one folder per entry) are read through
:class:`ShippedZoo`, a read-only zoo with one revision per entry.
"""

from __future__ import annotations

import hashlib
import os
import re
import shutil
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from .card import read_card
from .entry import ALLOWED_FILES, sha256_file, verify_entry

_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*(/[A-Za-z0-9][A-Za-z0-9._-]*)?$")
_REV_RE = re.compile(r"^[0-9a-f]{4,64}$")
_TAG_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$")


def default_zoo_root() -> Path:
    """``$DMZOO_HOME/zoo``; without ``DMZOO_HOME``, ``$XDG_CACHE_HOME/dmzoo/zoo`` or ``~/.cache/dmzoo/zoo``."""
    home = os.environ.get("DMZOO_HOME")
    if home:
        return Path(home).expanduser() / "zoo"
    cache = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(cache) / "dmzoo" / "zoo"


def shipped_zoo_root() -> Path:
    """The project's ``zoo_cards/`` folder (next to the ``dmzoo`` package in a source checkout)."""
    return Path(__file__).resolve().parents[2] / "zoo_cards"


def write_shipped_entry(out: str | os.PathLike, name: str, stage: Callable[[Path], None],
                        check: Callable[[Path], None] | None = None) -> Path:
    """Build the entry ``out/name`` in a temporary folder beside it and swap it in, replacing an older one.

    ``stage(folder)`` writes the entry's files; the folder is then verified (:func:`verify_folder`)
    and, if given, ``check(folder)`` runs; only then does it take the entry's place. On any failure
    the temporary folder is removed and the previous entry stays as it was.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{name}.", dir=out))
    try:
        stage(tmp)
        verify_folder(tmp)
        if check is not None:
            check(tmp)
        tmp.chmod(0o755)  # mkdtemp creates 0700
        target = out / name
        if target.exists():
            shutil.rmtree(target)
        tmp.rename(target)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return target


def check_name(name: str) -> str:
    """A zoo name is ``name`` or ``org/name`` of letters, digits, ``.``, ``_`` and ``-``."""
    if not isinstance(name, str) or not _NAME_RE.match(name) or ".." in name:
        raise ValueError(f"invalid zoo name {name!r}: expected 'name' or 'org/name' of letters, digits, '.', '_', '-'")
    return name


def revision_id(folder: str | os.PathLike) -> str:
    """Content revision of an entry folder: 12 hex digits of the sha256 over its files' sha256."""
    folder = Path(folder)
    digest = hashlib.sha256()
    for name in sorted(ALLOWED_FILES):
        if (folder / name).is_file():
            digest.update(f"{name}:{sha256_file(folder / name)}\n".encode())
    return digest.hexdigest()[:12]


def _write_text_atomic(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def verify_folder(folder: str | os.PathLike) -> dict:
    """Parse the card of ``folder``, check its files against the card; return the card's front matter."""
    meta = read_card(folder)
    verify_entry(folder, meta["dmzoo"]["files"])
    return meta


@dataclass(frozen=True)
class EntryRef:
    """One resolved entry: its name, revision and verified folder."""

    name: str
    revision: str
    path: Path
    source: str  # "local", "shipped" or "hub"


class LocalZoo:
    """A zoo folder holding revisions of each entry (see the module docstring for the layout)."""

    def __init__(self, root: str | os.PathLike | None = None) -> None:
        self.root = Path(root).expanduser() if root is not None else default_zoo_root()

    def __repr__(self) -> str:
        return f"LocalZoo({str(self.root)!r})"

    def _entry_dir(self, name: str) -> Path:
        return self.root / check_name(name)

    def names(self) -> list[str]:
        """Every entry name that has a ``main`` ref, sorted."""
        if not self.root.is_dir():
            return []
        refs = sorted(self.root.glob("*/refs/main")) + sorted(self.root.glob("*/*/refs/main"))
        return sorted(str(p.parent.parent.relative_to(self.root).as_posix()) for p in refs)

    def revisions(self, name: str) -> list[str]:
        """The revisions of ``name`` in push order (oldest first)."""
        history = self._entry_dir(name) / "history"
        if not history.is_file():
            return []
        return list(dict.fromkeys(line.strip() for line in history.read_text().splitlines() if line.strip()))

    def refs(self, name: str) -> dict[str, str]:
        """Ref name -> revision id of ``name`` (``main`` and any tags)."""
        folder = self._entry_dir(name) / "refs"
        return {p.name: p.read_text().strip() for p in sorted(folder.glob("*")) if not p.name.startswith(".")}

    def push_folder(self, folder: str | os.PathLike, name: str, tag: str | None = None) -> EntryRef:
        """Publish the complete entry ``folder`` as a new revision of ``name`` and make it ``main``."""
        folder = Path(folder)
        verify_folder(folder)
        if tag is not None and (not _TAG_RE.match(tag) or _REV_RE.match(tag) or tag == "main"):
            raise ValueError(f"invalid tag {tag!r}: expected letters, digits, '.', '_', '-', not 'main' or a hex id")
        entry_dir = self._entry_dir(name)
        rev = revision_id(folder)
        target = entry_dir / "revisions" / rev
        if not target.is_dir():
            target.parent.mkdir(parents=True, exist_ok=True)
            tmp = Path(tempfile.mkdtemp(prefix=f".{rev}.", dir=target.parent))
            try:
                for file in folder.iterdir():
                    if file.name in ALLOWED_FILES:
                        shutil.copyfile(file, tmp / file.name)
                verify_folder(tmp)  # the copy is what will be served: check it, not the source
                os.chmod(tmp, 0o755)  # mkdtemp creates 0700
                os.replace(tmp, target)
            except BaseException:
                shutil.rmtree(tmp, ignore_errors=True)
                raise
        history = [r for r in self.revisions(name) if r != rev] + [rev]
        _write_text_atomic(entry_dir / "history", "\n".join(history) + "\n")
        if tag is not None:
            _write_text_atomic(entry_dir / "refs" / tag, rev + "\n")
        _write_text_atomic(entry_dir / "refs" / "main", rev + "\n")  # last: this is what makes the push visible
        return EntryRef(name, rev, target, "local")

    def tag(self, name: str, tag: str, revision: str) -> None:
        """Point ``refs/<tag>`` of ``name`` at an existing ``revision``."""
        if not _TAG_RE.match(tag) or _REV_RE.match(tag) or tag == "main":
            raise ValueError(f"invalid tag {tag!r}: expected letters, digits, '.', '_', '-', not 'main' or a hex id")
        if revision not in self.revisions(name):
            raise ValueError(f"{name!r} has no revision {revision!r}; known: {self.revisions(name)}")
        _write_text_atomic(self._entry_dir(name) / "refs" / tag, revision + "\n")

    def has(self, name: str) -> bool:
        return (self._entry_dir(name) / "refs" / "main").is_file()

    def resolve(self, name: str, revision: str | None = None) -> EntryRef:
        """The verified folder of ``name`` at ``revision`` (a ref, a revision id or its unique prefix)."""
        entry_dir = self._entry_dir(name)
        if not self.has(name):
            raise FileNotFoundError(f"no entry {name!r} in the local zoo {self.root}; `dmzoo zoo list` shows them")
        ref = revision or "main"
        refs = self.refs(name)
        if ref in refs:
            rev = refs[ref]
        else:
            matches = [r for r in self.revisions(name) if r.startswith(ref)] if _REV_RE.match(ref) else []
            if len(matches) != 1:
                known = sorted(refs) + self.revisions(name)
                why = "is ambiguous" if matches else "is unknown"
                raise ValueError(f"revision {ref!r} of {name!r} {why}; known refs and revisions: {known}")
            rev = matches[0]
        path = entry_dir / "revisions" / rev
        verify_folder(path)
        return EntryRef(name, rev, path, "local")


class ShippedZoo:
    """The read-only entries shipped with the project: ``<root>/<name>/`` holds one entry each."""

    def __init__(self, root: str | os.PathLike | None = None) -> None:
        self.root = Path(root) if root is not None else shipped_zoo_root()

    def names(self) -> list[str]:
        if not self.root.is_dir():
            return []
        return sorted(p.parent.name for p in self.root.glob("*/config.yaml"))

    def has(self, name: str) -> bool:
        return _NAME_RE.match(name) is not None and "/" not in name and (self.root / name / "config.yaml").is_file()

    def resolve(self, name: str, revision: str | None = None) -> EntryRef:
        if not self.has(name):
            raise FileNotFoundError(f"no shipped entry {name!r} in {self.root}")
        path = self.root / name
        verify_folder(path)
        rev = revision_id(path)
        if revision not in (None, "main") and not rev.startswith(revision):
            raise ValueError(f"the shipped entry {name!r} is at revision {rev}, not {revision!r}; "
                             f"pull that revision into the local zoo to load it")
        return EntryRef(name, rev, path, "shipped")
