"""Model cards: ``README.md`` with Hub-convention YAML front matter plus a ``dmzoo`` block.

Front matter follows the Hugging Face Hub model-card conventions (``library_name: dmzoo``,
``tags``, ``datasets``, ``model-index`` with the evaluated metrics), written and parsed through
``huggingface_hub``'s card API so the Hub renders it. The ``dmzoo`` block holds what loading needs
and what the Hub has no field for: the algorithm, task, default solver and steps, the format and
library versions, and the sha256 of every other file of the entry.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Any

from huggingface_hub import EvalResult, ModelCard, ModelCardData

import dmzoo

from .entry import CARD_NAME, file_hashes


def _card_body(name: str, dmzoo_meta: dict[str, Any], description: str) -> str:
    lines = [f"# {name}", ""]
    if description:
        lines += [description.strip(), ""]
    lines += [
        f"A `{dmzoo_meta['algorithm']}` checkpoint for dmzoo"
        + (f", trained on task `{dmzoo_meta['task']}`." if dmzoo_meta.get("task") else "."),
        "",
        "```python",
        "import dmzoo.zoo",
        f'model = dmzoo.zoo.load("{name}")',
        "```",
        "",
    ]
    evaluation = dmzoo_meta.get("evaluation")
    if evaluation:
        lines += ["## Evaluation", "", "| metric | value |", "| --- | --- |"]
        lines += [f"| {k} | {v:.4g} |" if isinstance(v, float) else f"| {k} | {v} |" for k, v in evaluation.items()]
        lines.append("")
    if dmzoo_meta.get("training_command"):
        lines += ["## Training", "", "```", str(dmzoo_meta["training_command"]), "```", ""]
    if dmzoo_meta.get("data_card"):
        lines += ["## Data", ""]
        lines += [f"- {k}: {v}" for k, v in dmzoo_meta["data_card"].items()]
        lines.append("")
    return "\n".join(lines)


def build_card(folder: str | os.PathLike, name: str, config: dict[str, Any], *, task: str | None = None,
               dataset: str | None = None, evaluation: dict[str, Any] | None = None,
               default_solver: str | None = None, default_steps: int | None = None,
               training_command: str | None = None, data_card: dict[str, Any] | None = None,
               tags: list[str] | None = None, description: str = "") -> str:
    """The card text for the files now in ``folder`` (their sha256 is recorded in it).

    ``evaluation`` holds the measured score (``score``, and optionally ``score_ci_low`` /
    ``score_ci_high`` / ``episodes`` / ``solver`` / ``steps`` / ``step``); its ``score`` becomes the
    ``model-index`` metric.
    """
    meta: dict[str, Any] = {
        "algorithm": config["algorithm"], "task": task, "default_solver": default_solver,
        "default_steps": default_steps, "format_version": config.get("format_version"),
        "dmzoo_version": dmzoo.__version__, "files": file_hashes(folder),
    }
    if evaluation:
        meta["evaluation"] = {k: (float(v) if isinstance(v, float) else v) for k, v in evaluation.items()}
    if training_command:
        meta["training_command"] = training_command
    if data_card:
        meta["data_card"] = dict(data_card)
    meta = {k: v for k, v in meta.items() if v is not None}
    eval_results = None
    if evaluation and evaluation.get("score") is not None:
        eval_results = [EvalResult(
            task_type="reinforcement-learning", task_name=task, dataset_type=dataset or task or "unknown",
            dataset_name=dataset or task or "unknown", metric_type="score", metric_name="score",
            metric_value=float(evaluation["score"]),
        )]
    all_tags = ["dmzoo", "diffusion", config["algorithm"], *([task] if task else []), *(tags or [])]
    data = ModelCardData(
        library_name="dmzoo", tags=list(dict.fromkeys(all_tags)), datasets=[dataset] if dataset else None,
        model_name=name, eval_results=eval_results, dmzoo=meta,
    )
    return f"---\n{data.to_yaml()}\n---\n\n{_card_body(name, meta, description)}"


def write_card(folder: str | os.PathLike, text: str) -> Path:
    """Write ``README.md`` into ``folder`` through a temporary file and a rename."""
    folder = Path(folder)
    fd, tmp = tempfile.mkstemp(prefix=".README.", dir=folder)
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
        os.chmod(tmp, 0o644)  # mkstemp creates 0600; a card is as readable as the other files
        os.replace(tmp, folder / CARD_NAME)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return folder / CARD_NAME


def read_card(folder_or_file: str | os.PathLike) -> dict[str, Any]:
    """The card's front matter as a dict; ``ValueError`` when it has no ``dmzoo`` block."""
    path = Path(folder_or_file)
    if path.is_dir():
        path = path / CARD_NAME
    if not path.is_file():
        raise FileNotFoundError(f"{path} not found: a dmzoo entry carries its model card as {CARD_NAME}")
    meta = ModelCard(path.read_text(encoding="utf-8"), ignore_metadata_errors=True).data.to_dict()
    block = meta.get("dmzoo")
    if not isinstance(block, dict) or not isinstance(block.get("files"), dict) or "algorithm" not in block:
        raise ValueError(f"{path} is not a dmzoo model card: its front matter needs a 'dmzoo' block with "
                         f"'algorithm' and 'files' (sha256 of each file)")
    return meta


def card_summary(meta: dict[str, Any]) -> dict[str, Any]:
    """The fields ``dmzoo zoo list`` shows: algorithm, task, score and default sampling."""
    block = meta["dmzoo"]
    evaluation = block.get("evaluation") or {}
    return {"algorithm": block.get("algorithm"), "task": block.get("task"), "score": evaluation.get("score"),
            "default_solver": block.get("default_solver"), "default_steps": block.get("default_steps")}
