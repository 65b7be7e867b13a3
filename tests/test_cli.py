"""The ``dmzoo`` dispatcher: key=value arguments for every sub-command, one-line errors."""

from __future__ import annotations

import pytest

from dmzoo.cli import COMMANDS, as_flags, main, parse_overrides


def test_key_value_arguments_become_flags_for_argparse_commands() -> None:
    assert as_flags(["tag=pusht", "json=true", "verbose=false"]) == ["--tag", "pusht", "--json"]
    assert as_flags(["make", "pusht_state", "out=/tmp/x", "num_envs=2"]) == ["make", "pusht_state", "--out", "/tmp/x",
                                                                               "--num-envs", "2"]
    # a value of a flag and options already in flag form pass through untouched
    assert as_flags(["--rename", "a=b", "--episodes=3"]) == ["--rename", "a=b", "--episodes=3"]


def test_parse_overrides_reads_yaml_scalars_and_rejects_unknown_keys() -> None:
    assert parse_overrides(["steps=10", "solver=ddim", "temperature=0.5", "progress=false"]) == {
        "steps": 10, "solver": "ddim", "temperature": 0.5, "progress": False}
    with pytest.raises(ValueError, match="not key=value"):
        parse_overrides(["steps"])
    with pytest.raises(ValueError, match="unknown option 'stepz'"):
        parse_overrides(["stepz=3"], allowed={"steps"})


def test_dispatch_table_and_errors(capsys) -> None:
    assert {"train", "eval", "tasks", "data"} <= set(COMMANDS)
    assert main(["nope"]) == 2
    assert "unknown command 'nope'" in capsys.readouterr().err
    assert main(["tasks", "tag=pusht"]) == 0
    out = capsys.readouterr().out
    assert "pusht-keypoints" in out and "hopper" not in out
    assert main(["eval", "solver=ddim"]) == 2
    assert capsys.readouterr().err.strip() == "error: model=RUN_OR_EXPORT_DIR is required"
    assert main(["eval", "model=/no/such/run"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error:") and "/no/such/run" in err and "does not exist" in err and "\n" not in err
