import os

import numpy as np
import pytest
import torch
import yaml

import dmzoo.zoo as dz
from dmzoo.algos import save_export
from dmzoo.zoo.entry import ChecksumError

from zoo_tiny_policy import TinyPolicy

OBS = np.array([[0.1, -0.2, 0.3], [1.0, 0.5, -1.5]], dtype=np.float32)


def test_export_without_card_is_not_an_entry(export_dir, zoo):
    with pytest.raises(FileNotFoundError, match="README.md"):
        dz.load(export_dir)


def test_round_trip_through_local_zoo(export_dir, zoo):
    from dmzoo.algos import load_export

    expected = load_export(export_dir)
    ref = dz.publish(export_dir, "tiny", task="pusht", default_solver="ddim", default_steps=5,
                     evaluation={"score": 0.5, "episodes": 4})
    assert ref.path.parent == zoo.root / "tiny" / "revisions"
    assert str(zoo.root) == os.path.join(os.environ["DMZOO_HOME"], "zoo")
    model = dz.load("tiny")
    assert isinstance(model, TinyPolicy)
    for solver in TinyPolicy.SOLVERS:
        for steps in (1, 7):
            np.testing.assert_array_equal(model.act(OBS, solver=solver, steps=steps),
                                          expected.act(OBS, solver=solver, steps=steps))
    for k, v in expected.state_dict().items():
        assert torch.equal(v, model.state_dict()[k])
    assert model.zoo_entry["revision"] == ref.revision and model.zoo_entry["default_steps"] == 5
    card = dz.read_card(ref.path)
    assert card["library_name"] == "dmzoo" and "pusht" in card["tags"]
    assert card["model-index"][0]["results"][0]["metrics"][0]["value"] == 0.5
    assert set(card["dmzoo"]["files"]) == {"config.yaml", "model.safetensors"}


def test_pinned_revision_keeps_loading_after_newer_push(export_dir, zoo, tmp_path):
    first = dz.publish(export_dir, "tiny")
    torch.manual_seed(1)
    second_export = save_export(TinyPolicy(), tmp_path / "export2")
    second = dz.publish(second_export, "tiny", tag="v2")
    assert first.revision != second.revision
    assert zoo.revisions("tiny") == [first.revision, second.revision]
    old, new = dz.load(f"tiny@{first.revision}"), dz.load("tiny")
    assert new.zoo_entry["revision"] == second.revision
    assert dz.load("tiny@v2").zoo_entry["revision"] == second.revision
    assert dz.load(f"tiny@{first.revision[:6]}").zoo_entry["revision"] == first.revision
    assert not np.array_equal(old.act(OBS), new.act(OBS))
    with pytest.raises(ValueError, match="revision 'nope' of 'tiny' is unknown"):
        dz.load("tiny@nope")
    # pushing identical files again is the same revision, now current again
    assert dz.publish(export_dir, "tiny").revision == first.revision
    assert dz.load("tiny").zoo_entry["revision"] == first.revision


def test_flipped_byte_is_refused(export_dir, zoo):
    ref = dz.publish(export_dir, "tiny")
    weights = ref.path / "model.safetensors"
    data = bytearray(weights.read_bytes())
    data[-1] ^= 0x01
    weights.write_bytes(bytes(data))
    with pytest.raises(ChecksumError, match="checksum mismatch for .*model.safetensors"):
        dz.load("tiny")


@pytest.mark.parametrize("stray", ["model.ckpt", "pytorch_model.bin", "modeling.py"])
def test_unknown_or_pickle_file_is_never_loaded(export_dir, zoo, stray, monkeypatch):
    ref = dz.publish(export_dir, "tiny")
    torch.save({"x": 1}, ref.path / stray)
    loaded = []
    monkeypatch.setattr("torch.load", lambda *a, **k: loaded.append(a))
    with pytest.raises(ValueError, match=f"may not contain: \\['{stray}'\\]"):
        dz.load("tiny")
    assert loaded == []
    # and it cannot be published either
    with pytest.raises(ValueError, match="may not contain"):
        zoo.push_folder(ref.path, "other")


def test_interrupted_push_leaves_previous_revision(export_dir, zoo, tmp_path, monkeypatch):
    first = dz.publish(export_dir, "tiny")
    torch.manual_seed(3)
    newer = save_export(TinyPolicy(), tmp_path / "export3")
    import shutil

    real_copy, calls = shutil.copyfile, []

    def failing_copy(src, dst, *a, **k):
        calls.append(dst)
        if len(calls) == 2:
            raise KeyboardInterrupt("power cut")
        return real_copy(src, dst, *a, **k)

    monkeypatch.setattr("dmzoo.zoo.local.shutil.copyfile", failing_copy)
    with pytest.raises(KeyboardInterrupt):
        dz.publish(newer, "tiny")
    monkeypatch.setattr("dmzoo.zoo.local.shutil.copyfile", real_copy)
    assert dz.load("tiny").zoo_entry["revision"] == first.revision
    assert zoo.revisions("tiny") == [first.revision]
    assert [p.name for p in (zoo.root / "tiny" / "revisions").iterdir()] == [first.revision]


def test_older_format_fails_naming_the_version(export_dir, zoo):
    ref = dz.publish(export_dir, "tiny")
    config_path = ref.path / "config.yaml"
    config = yaml.safe_load(config_path.read_text())
    config["format_version"], config["dmzoo_version"] = 0, "0.0.1"
    config_path.write_text(yaml.safe_dump(config))
    card = (ref.path / "README.md").read_text()
    old = card.split("config.yaml: ")[1].split()[0]
    (ref.path / "README.md").write_text(card.replace(old, dz.entry.sha256_file(config_path)))
    with pytest.raises(ValueError, match="format_version 0.*install the dmzoo version that wrote it \\(0.0.1\\)"):
        dz.load("tiny")


def test_sources_and_errors(export_dir, zoo):
    assert dz.parse_source("hf://org/m@abc") == dz.Source("hub", "org/m", "abc")
    assert dz.parse_source("org/m@v1") == dz.Source("name", "org/m", "v1")
    assert dz.parse_source(str(export_dir)).kind == "path"
    with pytest.raises(ValueError, match="invalid zoo name"):
        dz.parse_source("bad name")
    with pytest.raises(FileNotFoundError, match="no zoo entry 'absent'"):
        dz.load("absent")
    with pytest.raises(FileNotFoundError, match="does not exist"):
        dz.load("./no/such/folder")
    with pytest.raises(ValueError, match="invalid Hub repository"):
        dz.parse_source("hf://just-a-name")


def test_list_entries(export_dir, zoo):
    dz.publish(export_dir, "tiny", task="pusht", evaluation={"score": 0.25})
    dz.publish(export_dir, "org/other")
    rows = {r["name"]: r for r in dz.list_entries()}
    assert set(rows) == {"tiny", "org/other"}
    assert rows["tiny"]["algorithm"] == "test-zoo-policy" and rows["tiny"]["score"] == 0.25
    assert rows["tiny"]["size"] > (export_dir / "model.safetensors").stat().st_size


def test_run_folder_card_takes_task_score_and_defaults_from_the_run(zoo, tmp_path):
    import json

    run = tmp_path / "run"
    save_export(TinyPolicy(), run / "export", extra_config={"task": "pusht", "dataset": "no-such-dataset"})
    (run / "metrics.json").write_text(json.dumps({"global_step": 40, "eval/score": 0.625, "eval/score_ci_low": 0.5,
                                                  "eval/score_ci_high": 0.75, "eval/episodes": 8.0}))
    ref = dz.publish(run, "from-run")
    block = dz.read_card(ref.path)["dmzoo"]
    assert block["task"] == "pusht"
    assert block["evaluation"] == {"score": 0.625, "score_ci_low": 0.5, "score_ci_high": 0.75, "episodes": 8,
                                   "step": 40}
    assert block["data_card"] == {"dataset": "no-such-dataset"}
    assert set(block["files"]) == {"config.yaml", "model.safetensors", "metrics.json"}


def test_card_default_sampling_becomes_the_module_default(export_dir, zoo):
    TinyPolicy.agent_requests.clear()
    dz.publish(export_dir, "tiny", default_solver="ddpm", default_steps=7)
    loaded = dz.load("tiny")
    assert loaded.sampling_defaults == {"solver": "ddpm", "steps": 7}
    loaded.make_agent()
    assert TinyPolicy.agent_requests == [("ddpm", 7)]
    assert TinyPolicy().sampling_defaults == {"solver": "ddim", "steps": 10}  # the class default is untouched


def test_shipped_entry_is_swapped_in_whole_or_not_at_all(export_dir, tmp_path):
    from dmzoo.zoo.api import stage_entry
    from dmzoo.zoo.local import revision_id, write_shipped_entry

    out = tmp_path / "cards"
    first = write_shipped_entry(out, "tiny", lambda f: stage_entry(export_dir, f, "tiny", task="toy", description="one"))
    before = revision_id(first)

    def failing_check(folder):
        raise ValueError("staged entry rejected")

    with pytest.raises(ValueError, match="rejected"):
        write_shipped_entry(out, "tiny", lambda f: stage_entry(export_dir, f, "tiny", task="toy", description="two"),
                            check=failing_check)
    assert revision_id(out / "tiny") == before and sorted(p.name for p in out.iterdir()) == ["tiny"]
    second = write_shipped_entry(out, "tiny", lambda f: stage_entry(export_dir, f, "tiny", task="toy",
                                                                    description="two"))
    assert second == out / "tiny" and revision_id(second) != before and "two" in (second / "README.md").read_text()
    assert oct(second.stat().st_mode & 0o777) == "0o755"
