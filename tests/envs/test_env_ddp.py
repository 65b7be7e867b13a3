"""A 2-process (gloo, CPU) evaluation reports exactly what a single process reports."""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

from toy_tasks import TOY_TASK, ScriptedAgent, register_toy

from dmzoo.envs.evaluate import evaluate

HERE = Path(__file__).parent


def test_two_process_evaluation_equals_one_process(tmp_path):
    episodes, num_envs, seed = 7, 2, 4
    out = tmp_path / "ddp.json"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(HERE), os.environ.get("PYTHONPATH", "")]))
    proc = subprocess.run(
        [sys.executable, str(HERE / "ddp_eval_worker.py"), str(out), str(episodes), str(num_envs), str(seed)],
        env=env, capture_output=True, text=True, timeout=240,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    ranks = [json.loads(Path(f"{out}.rank{r}").read_text()) for r in (0, 1)]

    register_toy()
    single = evaluate(ScriptedAgent(), TOY_TASK, episodes=episodes, num_envs=num_envs, seed=seed)
    single_records = [dataclasses.asdict(r) for r in single.records]
    for payload in ranks:
        assert payload["world_size"] == 2
        assert payload["records"] == json.loads(json.dumps(single_records))
        for key, value in single.summary.items():
            if key in ("latency_ms", "act_calls"):
                continue  # timing, and calls depend on how episodes were split over ranks
            assert payload["summary"][key] == value, key
            # distributed=False under the process group: each rank evaluates everything itself
            assert payload["local_summary"][key] == value, key
        assert payload["local_world_size"] == 1
        assert payload["lone_episodes"] == [0]
        assert payload["lone_score"] == single.records[0].score  # the same seed-0 episode
    assert [r["episode"] for r in ranks[0]["records"]] == list(range(episodes))
