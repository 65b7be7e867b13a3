"""The zoo's command line through the real ``dmzoo`` dispatcher, on a tiny policy and a real task."""

import json

import pytest
import torch
from zoo_tiny_policy import TinyPolicy

from dmzoo.algos import save_export
from dmzoo.zoo.cli import main
from dmzoo.zoo.cli import eval_main

TASK = "pointmaze-umaze"  # observation 6, action 2; episodes are cut to a few steps


@pytest.fixture
def maze_export(tmp_path):
    torch.manual_seed(0)
    return save_export(TinyPolicy(obs_dim=6, act_dim=2), tmp_path / "run" / "export")


def test_push_list_card_pull(maze_export, zoo, capsys):
    assert main(["zoo", "push", f"run={maze_export.parent}", "name=tiny", f"task={TASK}", "solver=ddim",
                 "steps=3", "command=dmzoo train algo=tiny"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("published tiny@")
    rev = out.split("@")[1].strip()
    assert main(["zoo", "list"]) == 0
    table = capsys.readouterr().out
    header, _, row = table.splitlines()[:3]
    assert header.split() == ["name", "algorithm", "task", "score", "size", "revision", "source"]
    assert row.split()[:3] == ["tiny", "test-zoo-policy", TASK] and rev in row
    assert main(["zoo", "list", "json=true"]) == 0
    assert json.loads(capsys.readouterr().out)[0]["default_steps"] == 3
    assert main(["zoo", "card", "tiny"]) == 0
    card = capsys.readouterr().out
    assert "library_name: dmzoo" in card and "dmzoo train algo=tiny" in card
    assert main(["zoo", "pull", f"tiny@{rev}"]) == 0
    assert "verified" in capsys.readouterr().out


def test_errors_are_one_line(maze_export, zoo, capsys):
    assert main(["zoo", "push", f"run={maze_export}", "name=tiny", "stesp=3"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "unknown option(s) ['stesp']" in err
    assert main(["zoo", "pull", "nothing-here"]) == 2
    assert "no zoo entry 'nothing-here'" in capsys.readouterr().err
    assert main(["zoo", "frobnicate"]) == 2
    assert main(["sweep", "model=x"]) == 2
    assert "missing required option(s) ['solvers', 'steps']" in capsys.readouterr().err


def test_eval_and_sweep_take_any_solver_and_steps(maze_export, zoo, capsys, tmp_path):
    assert main(["zoo", "push", f"run={maze_export}", "name=tiny", f"task={TASK}", "solver=ddim", "steps=3"]) == 0
    capsys.readouterr()
    TinyPolicy.agent_requests.clear()
    assert eval_main(["model=tiny", "episodes=2", "max_episode_steps=4", "progress=false"]) == 0
    assert "score" in capsys.readouterr().out
    assert eval_main(["model=tiny", "solver=ddpm", "steps=7", "episodes=2", "max_episode_steps=4",
                      "progress=false"]) == 0
    assert TinyPolicy.agent_requests == [("ddim", 3), ("ddpm", 7)]  # card defaults, then the override
    capsys.readouterr()
    TinyPolicy.agent_requests.clear()
    out = tmp_path / "sweep"
    assert main(["sweep", "model=tiny", "solvers=[ddpm,dpmsolver++]", "steps=[1,2,5]", "episodes=2",
                 "max_episode_steps=4", f"out={out}"]) == 0
    assert TinyPolicy.agent_requests == [(s, n) for s in ("ddpm", "dpmsolver++") for n in (1, 2, 5)]
    rows = json.loads((out / "sweep.json").read_text())
    assert [(r["solver"], r["steps"]) for r in rows] == TinyPolicy.agent_requests
    assert all(r["episodes"] == 2 for r in rows)
    assert (out / "sweep.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    md = (out / "sweep.md").read_text()
    assert "| ddpm |" in md and "5 steps" in md
    assert (out / "sweep.csv").read_text().splitlines()[0].startswith("solver,steps,score")


def test_project_dispatcher_runs_zoo_sweep_and_eval_of_zoo_names(maze_export, zoo, capsys, tmp_path):
    from dmzoo.cli import main as dmzoo_main

    assert dmzoo_main(["zoo", "push", f"run={maze_export}", "name=org/tiny", f"task={TASK}"]) == 0
    assert dmzoo_main(["zoo", "list"]) == 0
    assert "org/tiny" in capsys.readouterr().out
    TinyPolicy.agent_requests.clear()
    assert dmzoo_main(["eval", "model=org/tiny", "solver=ddpm", "steps=2", "episodes=2", "num_envs=1",
                       "max_episode_steps=3", "progress=false"]) == 0
    assert TinyPolicy.agent_requests == [("ddpm", 2)]
    assert dmzoo_main(["sweep", "model=org/tiny", "solvers=ddim", "steps=[1,4]", "episodes=1",
                       "max_episode_steps=3", f"out={tmp_path / 's'}"]) == 0
    assert (tmp_path / "s" / "sweep.png").is_file()
