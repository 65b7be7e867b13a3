"""The Hub backend over real HTTP on loopback: olah serves local git repositories as a Hub.

olah (a self-hosted Hub mirror, read-only) answers ``model_info``, ``snapshot_download`` and
``hf_hub_download`` for ``models/<org>/<repo>`` git repositories under its mirrors path. It has no
upload endpoint, so for publishing only the network call (``HfApi.upload_folder`` and
``create_repo``) is replaced, and the test checks what would have been sent - then commits exactly
that into a git repository olah serves and pulls it back.
"""

import os
import shutil
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest
import torch

import dmzoo.zoo as dz
from dmzoo.algos import load_export, save_export
from dmzoo.zoo.entry import ChecksumError, sha256_file
from zoo_tiny_policy import TinyPolicy

pytest.importorskip("olah", reason="olah (dev extra) serves the loopback Hub")
if shutil.which("git") is None:
    pytest.skip("git is needed to build the repositories olah serves", allow_module_level=True)

OBS = np.array([[0.3, 0.1, -0.7]], dtype=np.float32)


def _git(repo: Path, *args: str) -> str:
    env = {**os.environ, "GIT_AUTHOR_NAME": "t", "GIT_AUTHOR_EMAIL": "t@example.com",
           "GIT_COMMITTER_NAME": "t", "GIT_COMMITTER_EMAIL": "t@example.com"}
    return subprocess.run(["git", *args], cwd=repo, env=env, check=True, capture_output=True, text=True).stdout.strip()


def commit_files(repo: Path, files: dict[str, bytes], message: str) -> str:
    """Replace the tree of ``repo`` by ``files`` and commit; returns the commit sha."""
    if not (repo / ".git").exists():
        repo.mkdir(parents=True)
        _git(repo, "init", "-q", "-b", "main")
    for p in repo.iterdir():
        if p.name != ".git":
            p.unlink()
    for name, data in files.items():
        (repo / name).write_bytes(data)
    _git(repo, "add", "-A")
    _git(repo, "commit", "-q", "-m", message)
    return _git(repo, "rev-parse", "HEAD")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def sent(monkeypatch, tmp_path):
    """Replace the Hub's network calls of a push; record the repository and the files sent."""
    calls = []

    def create_repo(self, repo_id, **kwargs):
        calls.append(("create_repo", repo_id, kwargs))

    def upload_folder(self, *, repo_id, folder_path, **kwargs):
        files = {p.name: p.read_bytes() for p in Path(folder_path).iterdir() if p.is_file()}
        calls.append(("upload_folder", repo_id, {**kwargs, "files": files}))
        return type("CommitInfo", (), {"oid": "f" * 40})()

    monkeypatch.setattr("huggingface_hub.HfApi.create_repo", create_repo)
    monkeypatch.setattr("huggingface_hub.HfApi.upload_folder", upload_folder)
    return calls


def test_push_sends_a_verified_entry(export_dir, sent):
    hub = dz.HubZoo(endpoint="http://127.0.0.1:9")  # never contacted: the network calls are replaced
    ref = dz.publish(export_dir, "hf://org/tiny", zoo=hub, task="pusht", default_solver="ddim", default_steps=4)
    assert ref.revision == "f" * 40 and ref.source == "hub"
    (kind0, repo0, _), (kind1, repo1, kwargs) = sent
    assert (kind0, repo0, kind1, repo1) == ("create_repo", "org/tiny", "upload_folder", "org/tiny")
    files = kwargs["files"]
    assert set(files) == {"config.yaml", "model.safetensors", "README.md"}
    assert files["model.safetensors"] == (export_dir / "model.safetensors").read_bytes()
    assert set(kwargs["allow_patterns"]) == set(dz.ALLOWED_FILES)
    card = files["README.md"].decode()
    assert card.startswith("---\n") and "library_name: dmzoo" in card
    assert sha256_file(export_dir / "model.safetensors") in card


@pytest.fixture
def olah_hub(tmp_path):
    """Start olah on a free loopback port over ``mirrors/``; yields (endpoint, mirrors folder)."""
    mirrors = tmp_path / "mirrors"
    (mirrors / "models").mkdir(parents=True)
    port = _free_port()
    config = tmp_path / "olah.toml"
    config.write_text(
        f'[basic]\nhost = "127.0.0.1"\nport = {port}\nrepos-path = "{tmp_path / "olah_repos"}"\n'
        f'mirrors-path = ["{mirrors}"]\n[accessibility]\noffline = true\n'
    )
    holder = {}

    def start():
        command = [sys.executable, "-c", "from olah.server import cli; cli()", "-c", str(config)]
        holder["proc"] = subprocess.Popen(command, cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        url = f"http://127.0.0.1:{port}"
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            try:
                urllib.request.urlopen(url + "/", timeout=1)
                return url
            except urllib.error.HTTPError:
                return url  # the server answers (404 for the root page)
            except OSError:
                if holder["proc"].poll() is not None:
                    pytest.fail("olah exited at start-up")
                time.sleep(0.2)
        pytest.fail("olah did not start within 60 s")

    yield start, mirrors
    if "proc" in holder:
        holder["proc"].terminate()
        holder["proc"].wait(timeout=20)


def test_pull_over_loopback_hub(export_dir, sent, olah_hub, tmp_path, monkeypatch):
    start, mirrors = olah_hub
    hub_push = dz.HubZoo(endpoint="http://127.0.0.1:9")
    dz.publish(export_dir, "hf://org/tiny", zoo=hub_push, default_solver="ddim", default_steps=4)
    first_files = sent[-1][2]["files"]
    torch.manual_seed(5)
    newer = save_export(TinyPolicy(), tmp_path / "newer")
    dz.publish(newer, "hf://org/tiny", zoo=hub_push)
    second_files = sent[-1][2]["files"]
    # what was sent becomes the served repository: two commits on main
    repo = mirrors / "models" / "org" / "tiny"
    rev1 = commit_files(repo, first_files, "first")
    rev2 = commit_files(repo, second_files, "second")
    # a corrupt copy (one weight byte flipped, card unchanged) and one carrying a pickle
    flipped = dict(first_files)
    weights = bytearray(flipped["model.safetensors"])
    weights[-1] ^= 0x01
    flipped["model.safetensors"] = bytes(weights)
    commit_files(mirrors / "models" / "org" / "corrupt", flipped, "corrupt")
    commit_files(mirrors / "models" / "org" / "pickled", {**first_files, "model.ckpt": b"\x80\x04K\x01."}, "pickle")
    endpoint = start()

    cache = tmp_path / "hf_cache"
    hub = dz.HubZoo(endpoint=endpoint, cache_dir=cache)
    expected_old, expected_new = load_export(export_dir), load_export(newer)
    old = dz.load(f"hf://org/tiny@{rev1}", hub=hub)
    np.testing.assert_array_equal(old.act(OBS, solver="ddpm", steps=3), expected_old.act(OBS, solver="ddpm", steps=3))
    assert old.zoo_entry["revision"] == rev1 and old.zoo_entry["default_steps"] == 4
    new = dz.load("hf://org/tiny", hub=hub)
    assert new.zoo_entry["revision"] == rev2
    np.testing.assert_array_equal(new.act(OBS), expected_new.act(OBS))
    assert dz.read_card(hub.card_path("org/tiny", rev1))["dmzoo"]["default_solver"] == "ddim"

    with pytest.raises(ChecksumError, match="model.safetensors"):
        dz.load("hf://org/corrupt", hub=hub)
    with pytest.raises(ValueError, match=r"may not contain: \['model.ckpt'\]"):
        dz.load("hf://org/pickled", hub=hub)
    assert not list(cache.rglob("model.ckpt")), "the pickle must never be downloaded"

    # the CLI path: HF_ENDPOINT from the environment, entry pulled into the local zoo
    env = {**os.environ, "HF_ENDPOINT": endpoint, "HF_HUB_CACHE": str(cache), "DMZOO_HOME": str(tmp_path / "home"),
           "HF_HUB_DISABLE_TELEMETRY": "1"}
    out = subprocess.run([sys.executable, "-m", "dmzoo.zoo.cli", "zoo", "pull", f"hf://org/tiny@{rev1}"], env=env,
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    monkeypatch.setenv("DMZOO_HOME", str(tmp_path / "home"))
    offline = dz.load("org/tiny")
    np.testing.assert_array_equal(offline.act(OBS), expected_old.act(OBS))


@pytest.mark.skipif(not (os.environ.get("DMZOO_TEST_HUB_REPO") and os.environ.get("HF_TOKEN")),
                    reason="needs network access to a Hub, a token (HF_TOKEN) and a writable DMZOO_TEST_HUB_REPO")
def test_real_hub_round_trip(export_dir):
    repo = os.environ["DMZOO_TEST_HUB_REPO"]
    ref = dz.publish(export_dir, f"hf://{repo}")
    model = dz.load(f"hf://{repo}@{ref.revision}")
    np.testing.assert_array_equal(model.act(OBS), load_export(export_dir).act(OBS))
