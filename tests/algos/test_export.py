import pytest
import torch
import yaml
from torch import nn

from dmzoo.algos import load_export, register_algorithm, save_export


@register_algorithm("test-linear")
class LinearAlgo(nn.Module):
    def __init__(self, dim: int = 3, scale: float = 1.0):
        super().__init__()
        self.dim, self.scale = dim, scale
        self.lin = nn.Linear(dim, dim)
        self.register_buffer("mean", torch.zeros(dim))

    def config_params(self):
        return {"dim": self.dim, "scale": self.scale}


def test_round_trip_is_bit_exact(tmp_path):
    m = LinearAlgo(4, 2.0)
    m.mean.fill_(0.5)
    folder = save_export(m, tmp_path / "export")
    again = load_export(folder)
    assert isinstance(again, LinearAlgo) and again.dim == 4
    for k, v in m.state_dict().items():
        assert torch.equal(v, again.state_dict()[k])
    with pytest.raises(FileExistsError):
        save_export(m, folder)


def test_errors_name_the_problem(tmp_path):
    folder = save_export(LinearAlgo(), tmp_path / "e")
    config = yaml.safe_load((folder / "config.yaml").read_text())
    config["format_version"] = 99
    (folder / "config.yaml").write_text(yaml.safe_dump(config))
    with pytest.raises(ValueError, match="format_version 99"):
        load_export(folder)
    config["format_version"], config["algorithm"] = 1, "nope"
    (folder / "config.yaml").write_text(yaml.safe_dump(config))
    with pytest.raises(ValueError, match="unknown algorithm 'nope'"):
        load_export(folder)
    config["algorithm"], config["params"] = "test-linear", {"dimm": 3}
    (folder / "config.yaml").write_text(yaml.safe_dump(config))
    with pytest.raises(ValueError, match="cannot build"):
        load_export(folder)
    with pytest.raises(FileNotFoundError):
        load_export(tmp_path / "missing")
