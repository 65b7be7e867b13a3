import pytest
import torch
from zoo_tiny_policy import TinyPolicy

from dmzoo.algos import save_export


@pytest.fixture
def export_dir(tmp_path):
    """An exported TinyPolicy with random weights and a non-zero normaliser buffer."""
    torch.manual_seed(0)
    m = TinyPolicy()
    m.obs_mean.fill_(0.25)
    return save_export(m, tmp_path / "export")


@pytest.fixture
def zoo(tmp_path, monkeypatch):
    """A fresh local zoo selected through DMZOO_HOME, and an empty shipped zoo."""
    monkeypatch.setenv("DMZOO_HOME", str(tmp_path / "home"))
    monkeypatch.setattr("dmzoo.zoo.local.shipped_zoo_root", lambda: tmp_path / "no_shipped")
    from dmzoo.zoo import LocalZoo

    return LocalZoo()
