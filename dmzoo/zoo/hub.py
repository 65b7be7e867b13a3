"""The Hugging Face Hub backend: ``hf://org/name@rev`` against huggingface.co or any Hub-compatible endpoint.

Everything goes through ``huggingface_hub`` itself: ``upload_folder`` to publish, ``model_info`` to
list a revision's files before anything is fetched, ``snapshot_download`` / ``hf_hub_download``
(into the usual Hub cache, so a pulled revision loads offline later). The endpoint is
``HF_ENDPOINT`` unless given, and the token comes from the usual places (``HF_TOKEN``, the
``hf auth login`` file) unless given. A repository holding any file outside the entry's allowed
set is refused before download, and only the allowed files are ever requested.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

from huggingface_hub import HfApi, hf_hub_download, snapshot_download

from .entry import ALLOWED_FILES, CARD_NAME, check_file_names
from .local import EntryRef, verify_folder

_REPO_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*/[A-Za-z0-9][A-Za-z0-9._-]*$")


def check_repo_id(repo_id: str) -> str:
    if not isinstance(repo_id, str) or not _REPO_RE.match(repo_id) or ".." in repo_id:
        raise ValueError(f"invalid Hub repository {repo_id!r}: expected 'org/name'")
    return repo_id


class HubZoo:
    """Publish and fetch zoo entries as Hub model repositories.

    Args:
        endpoint: Hub URL; ``None`` uses ``HF_ENDPOINT`` (default https://huggingface.co).
        token: access token; ``None`` uses the token from the usual places.
        cache_dir: Hub cache folder; ``None`` uses ``HF_HUB_CACHE`` / ``HF_HOME``.
    """

    def __init__(self, endpoint: str | None = None, token: str | None = None,
                 cache_dir: str | os.PathLike | None = None) -> None:
        self.api = HfApi(endpoint=endpoint, token=token)
        self.endpoint = self.api.endpoint
        self.token = token
        self.cache_dir = None if cache_dir is None else str(cache_dir)

    def __repr__(self) -> str:
        return f"HubZoo({self.endpoint!r})"

    def push_folder(self, folder: str | os.PathLike, repo_id: str, revision: str | None = None,
                    commit_message: str | None = None, private: bool | None = None) -> EntryRef:
        """Upload the verified entry ``folder`` as one commit; the new commit id is the revision."""
        check_repo_id(repo_id)
        folder = Path(folder)
        verify_folder(folder)
        self.api.create_repo(repo_id, repo_type="model", exist_ok=True, private=private)
        info = self.api.upload_folder(
            repo_id=repo_id, folder_path=str(folder), repo_type="model", revision=revision,
            commit_message=commit_message or f"dmzoo: publish {repo_id}", allow_patterns=list(ALLOWED_FILES),
        )
        return EntryRef(repo_id, str(getattr(info, "oid", "") or ""), folder, "hub")

    def _check_listing(self, repo_id: str, revision: str) -> str:
        info = self.api.model_info(repo_id, revision=revision)
        names = [s.rfilename for s in (info.siblings or [])]
        check_file_names(names, f"hf://{repo_id}@{revision}")
        return str(info.sha or revision)

    def resolve(self, repo_id: str, revision: str | None = None) -> EntryRef:
        """Download (or reuse from the cache) ``repo_id`` at ``revision`` and verify it."""
        check_repo_id(repo_id)
        sha = self._check_listing(repo_id, revision or "main")
        path = snapshot_download(
            repo_id, repo_type="model", revision=sha, allow_patterns=list(ALLOWED_FILES), cache_dir=self.cache_dir,
            endpoint=self.endpoint, token=self.token,
        )
        verify_folder(path)
        return EntryRef(repo_id, sha, Path(path), "hub")

    def card_path(self, repo_id: str, revision: str | None = None) -> Path:
        """Only the model card of ``repo_id`` at ``revision``, downloaded with ``hf_hub_download``."""
        check_repo_id(repo_id)
        return Path(hf_hub_download(repo_id, CARD_NAME, repo_type="model", revision=revision or "main",
                                    cache_dir=self.cache_dir, endpoint=self.endpoint, token=self.token))
