"""`dmzoo tasks` and `dmzoo eval` entry points."""

from __future__ import annotations

import json

from toy_tasks import TOY_TASK, ScriptedAgent, register_toy

from dmzoo.envs.cli import eval_main, tasks_main


def test_tasks_lists_every_task_with_its_score(capsys):
    assert tasks_main([]) == 0
    out = capsys.readouterr().out
    for name in ("pusht-keypoints", "hopper", "pointmaze-umaze", "kitchen-mixed", "lift"):
        assert name in out
    assert "D4RL-normalised return (hopper" in out


def test_tasks_json_and_tag_filter(capsys):
    assert tasks_main(["--tag", "pusht", "--json"]) == 0
    tasks = json.loads(capsys.readouterr().out)
    assert {t["name"] for t in tasks} == {"pusht", "pusht-keypoints", "pusht-corners", "pusht-image"}
    assert tasks_main(["--tag", "no-such-tag"]) == 2


def test_eval_with_a_loader_prints_summary_and_writes_json(tmp_path, capsys):
    register_toy()
    seen = {}

    def load_agent(source, sampling):
        seen.update(source=source, sampling=sampling)
        return ScriptedAgent()

    out = tmp_path / "result.json"
    rc = eval_main(
        [TOY_TASK, "--agent", "ckpt-dir", "--episodes", "3", "--solver", "ddim", "--steps", "5", "--output", str(out), "--no-progress"],
        load_agent=load_agent,
    )
    assert rc == 0
    assert seen == {"source": "ckpt-dir", "sampling": {"solver": "ddim", "steps": 5}}
    printed = capsys.readouterr().out
    assert "95% CI" in printed and "decision latency" in printed
    payload = json.loads(out.read_text())
    assert payload["summary"]["episodes"] == 3 and len(payload["records"]) == 3


def test_eval_random_agent_and_errors(capsys):
    register_toy()
    assert eval_main([TOY_TASK, "--episodes", "2", "--no-progress"]) == 0
    assert eval_main(["no-such-task"]) == 2
    assert "unknown task" in capsys.readouterr().err
    assert eval_main([TOY_TASK, "--agent", "some/checkpoint"]) == 2
    assert eval_main([TOY_TASK, "--steps", "3"]) == 2
