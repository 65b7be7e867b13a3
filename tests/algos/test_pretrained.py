"""Pretrained pieces: the iql_critic / inverse_dynamics command, load_pretrained by path and zoo name,
and IDQL / SfBC / QGPO starting from a pretrained critic (frozen or fine-tuned)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from test_offline_rl import fit

from dmzoo.algos.export import load_export, read_config, save_export
from dmzoo.algos.idql import IDQL
from dmzoo.algos.pretrained import (PretrainedInverseDynamics, PretrainedIQLCritic, load_pretrained, main,
                                    parse_arguments)
from dmzoo.algos.qgpo import QGPO
from dmzoo.algos.sfbc import SfBC
from dmzoo.data.store import EpisodeStore

OBS, ACT = 4, 2
CRITIC = {"hidden_dim": 16}


def _episode(rng: np.random.Generator, length: int) -> tuple[np.ndarray, np.ndarray]:
    """``s' = 0.9 s + [a, -a]``: the action is a linear function of the state change."""
    action = rng.uniform(-0.8, 0.8, (length, ACT)).astype(np.float32)
    obs = np.zeros((length, OBS), np.float32)
    for t in range(1, length):
        obs[t] = 0.9 * obs[t - 1] + np.concatenate([action[t - 1], -action[t - 1]])
    return obs, action


def _store(path: Path, episodes: int = 6, length: int = 30) -> Path:
    rng = np.random.default_rng(0)
    with EpisodeStore.create(path, attrs={"source": "unit"}) as store:
        for _ in range(episodes):
            obs, action = _episode(rng, length)
            trunc = np.zeros(length, bool)
            trunc[-1] = True
            store.append_episode({"obs": obs, "action": action, "reward": action[:, 0].copy(),
                                  "terminal": np.zeros(length, bool), "truncated": trunc})
    return path


@pytest.fixture(scope="module")
def critic_export(tmp_path_factory: pytest.TempPathFactory) -> Path:
    tmp = tmp_path_factory.mktemp("pre")
    torch.manual_seed(0)
    module = PretrainedIQLCritic(OBS, ACT, critic=CRITIC, optimizer={"lr": 3e-3})
    fit(module, 10, n=32, batch_size=32)
    return save_export(module, tmp / "iql")


def test_command_trains_and_exports_a_critic(tmp_path: Path) -> None:
    store = _store(tmp_path / "toy.zarr")
    out = tmp_path / "critic"
    rc = main(["iql_critic", f"dataset={store}", "steps=6", f"out={out}", "batch_size=32", "hidden_dim=16",
               "log_every=0"])
    assert rc == 0 and (out / "config.yaml").is_file() and (out / "model.safetensors").is_file()
    cfg = read_config(out)
    assert cfg["algorithm"] == "iql_critic" and cfg["pretrained"]["steps"] == 6
    module = load_pretrained(out, kind="iql_critic")
    assert int(module.updates) == 6 and module.critic_params["hidden_dim"] == 16
    # the normaliser was fitted on the store's observations (not the identity)
    assert not torch.allclose(module.obs_normalizer.state_dict()["std"], torch.ones(OBS))
    assert main(["iql_critic", f"dataset={store}", "steps=6", f"out={out}"]) == 2  # exists: not overwritten


def test_inverse_dynamics_learns(tmp_path: Path) -> None:
    store = _store(tmp_path / "toy.zarr")
    out = tmp_path / "invdyn"
    assert main(["inverse_dynamics", f"dataset={store}", "steps=150", f"out={out}", "batch_size=64", "lr=3e-3",
                 "hidden_dim=32", "log_every=0", "schedule=constant"]) == 0
    model = load_pretrained(out, kind="inverse_dynamics")
    assert isinstance(model, PretrainedInverseDynamics)
    obs, act = (torch.as_tensor(x) for x in _episode(np.random.default_rng(1), 200))  # unseen transitions
    err = (model.predict(obs[:-1], obs[1:]) - act[:-1]).pow(2).mean().item()
    # predicting zero would cost E[a^2] = 0.8^2 / 3 = 0.213 per entry
    assert err < 0.5 * 0.8**2 / 3, err
    with pytest.raises(ValueError, match="not a policy"):
        model.make_agent()


def test_load_pretrained_by_path_and_zoo_name(critic_export: Path, tmp_path: Path, monkeypatch) -> None:
    from dmzoo.zoo.api import publish
    from dmzoo.zoo.local import LocalZoo

    by_path = load_pretrained(critic_export, kind="iql_critic")
    monkeypatch.setenv("DMZOO_HOME", str(tmp_path / "home"))
    publish(critic_export, "tiny-iql-critic", zoo=LocalZoo())
    by_name = load_pretrained("tiny-iql-critic", kind="iql_critic")
    a, b = by_path.state_dict(), by_name.state_dict()
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    with pytest.raises(ValueError, match="expected inverse_dynamics"):
        load_pretrained(critic_export, kind="inverse_dynamics")
    with pytest.raises(FileNotFoundError, match="holds no config.yaml"):
        load_pretrained(tmp_path)
    with pytest.raises(FileNotFoundError):
        load_pretrained("no-such-entry")


@pytest.mark.parametrize("cls", [IDQL, SfBC, QGPO])
def test_policies_start_from_a_frozen_pretrained_critic(cls: type, critic_export: Path, tmp_path: Path) -> None:
    pre = load_pretrained(critic_export)
    torch.manual_seed(0)
    extra = {"fake_actions": {"candidates": 2, "steps": 1}} if cls is QGPO else {}
    net = {"hidden_dim": 16, "n_blocks": 1} if cls is IDQL else {"emb_dim": 8, "hidden_dims": [16, 8]}
    module = cls(OBS, ACT, network_params=net, critic=CRITIC, pretrained_critic=str(critic_export), **extra)
    assert module.freeze_critic and "critic" not in module.optimizer_groups()
    assert all(not p.requires_grad for p in module.critic.parameters())
    for key, value in pre.critic.state_dict().items():
        assert torch.equal(module.critic.state_dict()[key], value), key
    normalizer = {k: v.clone() for k, v in module.obs_normalizer.state_dict().items()}
    actor = {k: v.clone() for k, v in module.actor.state_dict().items()}
    fit(module, 3, n=32, batch_size=32)
    # the critic and its normaliser stayed as loaded; the actor trained
    for key, value in pre.critic.state_dict().items():
        assert torch.equal(module.critic.state_dict()[key], value), key
    assert all(torch.equal(module.obs_normalizer.state_dict()[k], v) for k, v in normalizer.items())
    assert any(not torch.equal(module.actor.state_dict()[k], v) for k, v in actor.items())
    # the export does not need the pretrained folder any more
    save_export(module, tmp_path / "m")
    assert read_config(tmp_path / "m")["params"]["pretrained_critic"] is None
    again = load_export(tmp_path / "m")
    assert torch.equal(again.critic.q1.net[0].weight, pre.critic.q1.net[0].weight)


def test_fine_tuned_pretrained_critic_trains(critic_export: Path) -> None:
    pre = load_pretrained(critic_export)
    module = SfBC(OBS, ACT, network_params={"emb_dim": 8, "hidden_dims": [16, 8]}, critic=CRITIC,
                  pretrained_critic=str(critic_export), freeze_critic=False, optimizer={"lr": 1e-2})
    assert {"value", "critic", "actor"} == set(module.optimizer_groups())
    fit(module, 3, n=32, batch_size=32)
    assert not torch.equal(module.critic.q1.net[0].weight, pre.critic.q1.net[0].weight)


def test_mismatched_pretrained_critic_and_bad_arguments(critic_export: Path) -> None:
    with pytest.raises(ValueError, match="pretrained critic"):
        SfBC(OBS + 1, ACT, critic=CRITIC, pretrained_critic=str(critic_export))
    with pytest.raises(ValueError, match="pretrained critic"):
        SfBC(OBS, ACT, critic={"hidden_dim": 32}, pretrained_critic=str(critic_export))
    with pytest.raises(ValueError, match="unknown option 'stpes'"):
        parse_arguments(["iql_critic", "dataset=x", "out=y", "stpes=3"])
    with pytest.raises(ValueError, match="needs out"):
        parse_arguments(["iql_critic", "dataset=x"])
    with pytest.raises(ValueError, match="first argument"):
        parse_arguments(["critic"])
    assert parse_arguments(["inverse_dynamics", "dataset=x", "out=y", "steps=7"])[1]["steps"] == 7
