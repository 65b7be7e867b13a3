"""RolloutEvaluation under 2-process CPU DDP reports what a single-process evaluation reports."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "envs"))
from toy_tasks import TOY_TASK, ScriptedAgent, register_toy  # noqa: E402

from dmzoo.envs.evaluate import evaluate  # noqa: E402

WORKER = Path(__file__).resolve().parents[1] / "envs" / "ddp_rollout_worker.py"


@pytest.mark.slow  # ~25 s: Lightning starts two processes
def test_callback_under_ddp_matches_single_process(tmp_path):
    out = tmp_path / "rollout"
    proc = subprocess.run(
        [sys.executable, str(WORKER), str(out)], capture_output=True, text=True, timeout=300
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    register_toy()
    single = evaluate(ScriptedAgent(), TOY_TASK, episodes=7, num_envs=2, seed=4)
    for rank in (0, 1):
        payload = json.loads(Path(f"{out}.rank{rank}").read_text())
        assert payload["world"] == 2
        assert payload["episodes"] == list(range(7))
        for key, value in single.summary.items():
            if key not in ("latency_ms", "act_calls"):
                assert payload["summary"][key] == value, key
        assert payload["best"] == single.summary["score"]
