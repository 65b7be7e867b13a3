"""Every entry shipped in zoo_cards/ verifies, loads offline and samples with more than one solver."""

import numpy as np
import pytest
import torch

import dmzoo.zoo as dz
from dmzoo.envs.registry import get_task
from dmzoo.zoo.local import ShippedZoo

SHIPPED = ShippedZoo()
NAMES = SHIPPED.names()


def test_shipped_zoo_is_small():
    total = sum(p.stat().st_size for p in SHIPPED.root.rglob("*") if p.is_file()) if SHIPPED.root.is_dir() else 0
    assert total < 20 * 2**20, f"zoo_cards/ holds {total / 2**20:.1f} MiB; shipped entries must stay a few MB"


@pytest.mark.skipif(not NAMES, reason="no entries shipped in zoo_cards/")
@pytest.mark.parametrize("name", NAMES)
def test_shipped_entry_loads_and_resamples(name, monkeypatch, tmp_path):
    monkeypatch.setenv("DMZOO_HOME", str(tmp_path))  # an empty local zoo: the name must resolve to the shipped one
    model = dz.load(name)
    card = dz.read_card(SHIPPED.root / name)
    block = card["dmzoo"]
    assert card["library_name"] == "dmzoo" and block["training_command"] and block["data_card"]
    assert card["model-index"][0]["results"][0]["metrics"][0]["value"] == block["evaluation"]["score"]
    assert model.zoo_entry["source"] == "shipped"
    task = get_task(block["task"])
    if not hasattr(model, "make_agent"):
        pytest.skip(f"{name} is not a policy")
    obs_space, act_space = task.spaces()
    obs = np.stack([obs_space.sample() for _ in range(2)]).astype(np.float32)
    if getattr(model, "obs_steps", None):  # action-chunk policies take an observation history
        obs = np.repeat(obs[:, None], model.obs_steps, axis=1)
    actions = {}
    for solver in ("ddim", "ddpm", "dpmsolver++2m"):
        torch.manual_seed(0)
        a = model.make_agent(solver=solver, steps=3).act(obs)
        assert a.shape[0] == 2 and a.shape[-1] == act_space.shape[0] and np.isfinite(a).all()
        actions[solver] = a
    assert not np.array_equal(actions["ddim"], actions["ddpm"])  # the solver is really used
