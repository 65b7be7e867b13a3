"""The model-size table: dmzoo's denoisers at the paper's configurations match the paper's counts."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[2] / "scripts" / "bench" / "model_sizes.py"


@pytest.fixture(scope="module")
def table():
    spec = importlib.util.spec_from_file_location("model_sizes", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    sys.modules["model_sizes"] = module  # dataclasses look their module up while the file executes
    spec.loader.exec_module(module)
    return module.measure()


def test_every_paper_number_is_matched_within_5_percent_or_explained(table):
    with_paper = [r for r in table if r["paper_m"] is not None and not r["nominal"]]
    # Paper: Chi_UNet1d 68.91, Chi_Transformer 9.50, DiT1d 16.59 (x2), Pearce_MLP 0.83, Diffuser ~4, IDQL ~1.6, DD ~4.
    assert {r["model"] for r in with_paper} >= {"Chi_UNet1d", "Chi_Transformer", "DiT1d", "Pearce_MLP", "Janner_UNet1d", "LNResnet"}
    for r in with_paper:
        assert abs(r["diff"]) <= 0.05, r
        if abs(r["raw_diff"]) > 0.05:
            assert r["note"], f"{r['model']} differs by {r['raw_diff']:+.1%} without an explanation"


def test_every_denoiser_appears(table):
    assert {r["model"] for r in table} == {
        "Chi_UNet1d", "Chi_Transformer", "DiT1d", "Pearce_MLP", "Janner_UNet1d", "LNResnet", "SfBC_UNet", "DQL_MLP",
        "Pearce_Transformer",
    }
