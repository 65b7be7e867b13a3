"""The offline-RL training script's config merging (paper config + CPU preset + --set overrides)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

from dmzoo.algos.registry import build_algorithm

SCRIPT = Path(__file__).resolve().parents[2] / "scripts" / "train" / "offline_rl.py"


@pytest.fixture(scope="module")
def script():
    spec = importlib.util.spec_from_file_location("offline_rl_script", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_preset_overlays_the_paper_config(script) -> None:
    cfg = script.load_config(None, "idql_hopper_medium_cpu", ["params.iql_tau=0.8", "eval.episodes=5"])
    assert cfg["algo"] == "idql" and cfg["dataset"] == "hopper_medium"
    assert cfg["gradient_steps"] == 4000  # the preset's, not the paper's 2e6
    assert cfg["batch_size"] == 256 and cfg["params"]["optimizer"]["lr"] == 3.0e-4  # the paper's, kept
    assert cfg["params"]["iql_tau"] == 0.8 and cfg["eval"]["episodes"] == 5
    assert cfg["eval"]["sampling"] == {"candidates": 16} and cfg["eval"]["task"] == "hopper"


@pytest.mark.parametrize("algo", ["bc", "dql", "edp", "idql"])
def test_every_paper_config_builds(script, algo: str) -> None:
    cfg = script.load_config(algo, None, [])
    module = build_algorithm(algo, {"obs_dim": 11, "action_dim": 3, **cfg["params"]})
    assert module.config_params()["obs_dim"] == 11


def test_bad_overrides_are_rejected(script) -> None:
    with pytest.raises(ValueError, match="key=value"):
        script.load_config("dql", None, ["params.eta"])
    with pytest.raises(FileNotFoundError, match="nope"):
        script.load_config("nope", None, [])
    with pytest.raises(ValueError, match="unknown sampling"):
        cfg = script.load_config("dql", None, ["params.sampling.candidatez=3"])
        build_algorithm("dql", {"obs_dim": 11, "action_dim": 3, **cfg["params"]})
